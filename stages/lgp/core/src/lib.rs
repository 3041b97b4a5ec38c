//! Logic Geometric Programming's numerical core (DESIGN.md §5–§6), free of I/O: the logic
//! domain as data and the skeleton search ([`logic`]); the nonlinear program of one scene and
//! skeleton ([`nlp`]) with its step cost ([`nlp::StepCost`], the one definition of f_t and its
//! derivatives), its phase-end terms ([`terms`]) and its typed constraint rows ([`rows`]); the
//! augmented-Lagrangian Gauss–Newton solver and the projection ([`solver`]) on block-tridiagonal
//! systems ([`banded`]). The `skeletons` and `lgp` stages that run it over scenes and write
//! Parquet live in `tampkit-lgp-stage`.

pub mod banded;
pub mod logic;
pub mod nlp;
pub mod rows;
pub mod solver;
pub mod terms;

#[cfg(test)]
pub(crate) mod solve_tests;
