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

/// `fn $name(args) -> R` that runs `$body` compiled for AVX2 where the CPU
/// has it (checked by std once, then cached), else the portable build.
///
/// The portable build targets baseline x86-64 (SSE2: two `f64` per vector
/// op); AVX2 doubles that. Both copies compute the same IEEE operations in
/// the same order (no FMA: Rust never contracts `a * b + c`), so results
/// (scores, normal equations, and with them poses) are bit-for-bit the same on either path. `$body`
/// must be `#[inline(always)]` so that each copy compiles it for its own
/// features, and must not call closures in its loops (a closure does not
/// inherit the features, and its loop stays scalar).
macro_rules! avx2_or_portable {
    ($(#[$meta:meta])* fn $name:ident / $avx2:ident = $body:ident
        ($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty) => {
        $(#[$meta])*
        #[inline]
        fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                #[allow(
                    unsafe_code,
                    reason = "calling a target_feature function after detecting the feature"
                )]
                return unsafe { $avx2($($arg),*) };
            }
            $body($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx2($($arg: $ty),*) -> $ret {
            $body($($arg),*)
        }
    };
}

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
