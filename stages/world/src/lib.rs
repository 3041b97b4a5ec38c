//! The physical world of DESIGN.md §4: the scene ([`scene`]), two-Panda kinematics with
//! analytic Jacobians ([`kinematics`]), the collision model with signed distances and their
//! gradients ([`collision`]), the end-effector features φ(q) ([`features`]) and the camera
//! with its ray-casting depth and mask renderer ([`render`]); the seeded generator of the
//! numerical crates ([`rng`]) and order statistics for summaries ([`stats`]).
//!
//! Everything here is plain f64 numerics on nalgebra types with no I/O; the `scenes`, `lgp`,
//! `mpc` and `sim` stages build on it.

pub mod collision;
pub mod features;
pub mod kinematics;
pub mod render;
pub mod rng;
pub mod scene;
pub mod stats;

pub use kinematics::{Arm, DOF, RobotState, fk, q_home};
pub use scene::{Scene, StickPose};

#[cfg(test)]
mod tests;
