//! The error type of the geometry kernels.
//!
//! Every variant names the offending argument so that the binding layer can hand the user a
//! message that says which input was wrong and why.

/// An error from a geometry kernel.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeomError {
    /// An argument has the wrong shape, a non-finite value, an out-of-range index, and so on.
    #[error("{arg}: {reason}")]
    Invalid { arg: String, reason: String },
    /// The input is well formed but geometrically degenerate (collinear points, no faces,
    /// zero-area triangles only): the quantity asked for is not defined.
    #[error("{arg}: degenerate input: {reason}")]
    Degenerate { arg: String, reason: String },
    /// An iterative method found nothing to work with (for example ICP with no correspondences).
    #[error("{what}: {reason}")]
    NoConvergence { what: String, reason: String },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, GeomError>;

pub(crate) fn invalid(arg: &str, reason: impl Into<String>) -> GeomError {
    GeomError::Invalid {
        arg: arg.to_string(),
        reason: reason.into(),
    }
}

pub(crate) fn degenerate(arg: &str, reason: impl Into<String>) -> GeomError {
    GeomError::Degenerate {
        arg: arg.to_string(),
        reason: reason.into(),
    }
}

pub(crate) fn no_convergence(what: &str, reason: impl Into<String>) -> GeomError {
    GeomError::NoConvergence {
        what: what.to_string(),
        reason: reason.into(),
    }
}
