//! Errors of the simulation core.

/// An error from the robot model, kinematics or simulation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// An argument is malformed (shape, non-finite value, unknown name).
    #[error("{arg}: {reason}")]
    Invalid { arg: String, reason: String },
    /// A robot description could not be read: the file, the element and why.
    #[error("{path}: {reason}")]
    Model { path: String, reason: String },
}

pub type Result<T> = std::result::Result<T, SimError>;

pub(crate) fn invalid(arg: &str, reason: impl Into<String>) -> SimError {
    SimError::Invalid {
        arg: arg.to_string(),
        reason: reason.into(),
    }
}

impl From<dexman_geom::GeomError> for SimError {
    fn from(e: dexman_geom::GeomError) -> Self {
        match e {
            dexman_geom::GeomError::Invalid { arg, reason }
            | dexman_geom::GeomError::Degenerate { arg, reason } => {
                SimError::Invalid { arg, reason }
            }
            dexman_geom::GeomError::NoConvergence { what, reason } => {
                SimError::Invalid { arg: what, reason }
            }
        }
    }
}
