//! Geometry kernels of dexman, in pure Rust (no Python): nearest-neighbour queries, closest
//! points on triangle meshes, contact-prior extraction, rigid/similarity registration, plane
//! fitting, point-to-plane ICP, z-buffer rasterisation, the pose metrics of DexMan Appendix B
//! and the depth alignment of Appendix A.1–A.2.
//!
//! Conventions: metres and radians; points are `[f64; 3]`; 4×4 transforms are row-major
//! `[f64; 16]` at the boundary and [`Rigid`] inside; batched inputs are flat and frame-major.
//! Every fallible function returns [`GeomError`] naming the offending argument.

// `!(x > 0.0)` is how the kernels reject NaN together with the out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod contact;
pub mod depth;
pub mod error;
pub mod fusion;
pub mod icp;
pub mod mesh;
pub mod metrics;
pub mod nearest;
pub mod parallel;
pub mod plane;
pub mod raster;
pub mod register;
pub mod types;

pub use error::{GeomError, Result};
pub use types::{Rigid, P3};
