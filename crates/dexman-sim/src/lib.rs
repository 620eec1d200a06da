//! Simulation core of dexman (robot model, kinematics, rapier worlds, batched rollouts).
//!
//! The crate is laid out now so the workspace has its final shape; its stages arrive with the
//! robot-model and simulation-backend work. It depends on `dexman-geom` only, never on pyo3.
