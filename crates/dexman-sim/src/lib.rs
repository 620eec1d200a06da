//! Simulation core of dexman: the robot model read from MJCF, batched forward kinematics and
//! Jacobians, inverse kinematics, rapier worlds of a table and objects, and stable placement.
//! Pure Rust (no Python); errors are [`SimError`].
//!
//! Conventions: metres and radians; quaternions `(w, x, y, z)`; a joint vector `q` holds one
//! value per hinge/slide joint in the order of the description.

// `!(x > 0.0)` is how the checks reject NaN together with the out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod error;
pub mod ik;
pub mod kinematics;
pub mod mjcf;
pub mod placement;
pub mod scene;
pub mod vecenv;
pub mod world;

pub use error::{Result, SimError};
pub use kinematics::Model;
