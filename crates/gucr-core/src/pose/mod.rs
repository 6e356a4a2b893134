//! Absolute pose estimation on bearing vectors.
//!
//! Three layers, as in PoseLib:
//! * minimal and non-minimal solvers: [`p3p`] (Lambda Twist) and [`epnp`]
//!   (EPnP in its cross-product form for bearings);
//! * robust estimation: [`ransac`], generic over an [`Estimator`], with the
//!   absolute-pose estimator in [`absolute`];
//! * non-linear refinement: [`refine`] (Levenberg-Marquardt, Cauchy loss).
//!
//! [`estimate_absolute_pose`] composes them. Every pose maps world to camera
//! (`camera_from_world`); bearings are unit vectors in the camera frame (x
//! right, y down, z forward), anywhere on the sphere.

pub mod absolute;
pub mod epnp;
pub mod p3p;
pub mod problems;
pub mod ransac;
pub mod refine;

pub use absolute::{AbsolutePoseOptions, AbsolutePoseResult, Quality, estimate_absolute_pose};
pub use epnp::epnp;
pub use p3p::p3p;
pub use ransac::{Estimator, MinimalSolver, RansacOptions, Score, ScoreBound, ransac};
pub use refine::{RefineOptions, Residual, refine_pose};
