//! Cost-to-go and MPC's numerical core (DESIGN.md §7, paper §V-A), free of I/O: KODP, the
//! quadratic cost-to-go along an LGP solution, and the refinement it is built on ([`kodp`]);
//! the one-step MPC problem (an elastic SQP with clarabel) and noisy rollouts with it
//! ([`onestep`]). The `mpc` stage that writes rollouts as the `transitions` training set, and
//! the trajectory reader, live in `tampkit-mpc-stage`.

pub mod kodp;
pub mod onestep;

#[cfg(test)]
mod tests;
