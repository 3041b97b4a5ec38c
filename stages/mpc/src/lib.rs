//! Cost-to-go and MPC around LGP solutions (DESIGN.md §7, paper §V-A). So far: KODP, the
//! quadratic cost-to-go along a solution ([`kodp`]), checked against re-optimising the tail.

pub mod kodp;
pub mod onestep;

#[cfg(test)]
mod tests;
