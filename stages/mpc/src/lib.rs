//! Cost-to-go and MPC around LGP solutions (DESIGN.md §7, paper §V-A): KODP, the quadratic
//! cost-to-go along a solution ([`kodp`]); the one-step MPC problem and noisy rollouts with
//! it ([`onestep`]); the `mpc` stage that writes them as the `transitions` training set
//! ([`stage`]); and the streaming reader that training iterates trajectories with ([`reader`]).

pub mod kodp;
pub mod onestep;
pub mod reader;
pub mod stage;

#[cfg(test)]
mod tests;
