//! The evaluation's physics (DESIGN.md §9, paper §VI-B): [`physics::SimWorld`], the scene in
//! rapier3d-f64 with the arms driven kinematically by q, and [`replay`], the open-loop replay
//! of LGP paths that checks the simulator against the planner; [`mcap_log`] writes episodes as
//! MCAP for Foxglove and any MCAP reader.

pub mod mcap_log;
pub mod physics;
pub mod replay;

#[cfg(test)]
mod tests;
