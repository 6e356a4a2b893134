//! gucr-view tests, linked into one binary: scene loading, off-screen
//! rendering (pixel colours at known positions) and egui_kittest snapshots.

mod fixture;
mod load;
mod lod;
mod methods;
mod render;
mod snapshot;
mod web;
mod webdata;
