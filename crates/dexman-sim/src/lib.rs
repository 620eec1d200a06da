//! Simulation core of dexman: the robot model read from MJCF, batched forward kinematics and
//! Jacobians, and inverse kinematics. Pure Rust (no Python); errors are [`SimError`].
//!
//! Conventions: metres and radians; quaternions `(w, x, y, z)`; a joint vector `q` holds one
//! value per hinge/slide joint in the order of the description.

pub mod error;
pub mod ik;
pub mod kinematics;
pub mod mjcf;
pub mod placement;

pub use error::{Result, SimError};
pub use kinematics::Model;
