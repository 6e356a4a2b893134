//! `gucr` command-line tests, linked into one binary (one link, not one per file).

#![allow(
    clippy::too_many_lines,
    reason = "end-to-end tests read as one scenario, top to bottom"
)]

mod import_cli;
mod import_real;
mod instances_cli;
mod localise_layouts;
mod localise_missing;
mod localise_net;
mod localise_outputs;
mod localise_refine;
mod map_info;
mod plot_cli;
mod pnp;
mod synth_cli;
mod targets_cli;
mod view_cli;
