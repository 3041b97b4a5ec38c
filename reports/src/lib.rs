//! Reports: the paper's tables beside tampkit's numbers (DESIGN.md §10).
//!
//! The paper's own numbers as data ([`paper`]), transcribed from paper.md §VI-B; the tables
//! computed from a sweep's eval artifacts beside them ([`tables`]); Markdown, CSV, HTML with
//! SVG plots and polars frames ([`render`]); the report written content-addressed into the
//! store ([`report`]). Artifacts are read through `schemas` only; no stage crate is imported.

pub mod render;
pub mod report;
pub mod tables;

/// A published value: mean ± std over the paper's training seeds, in percent unless noted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Published {
    pub mean: f64,
    pub std: f64,
}

const fn p(mean: f64, std: f64) -> Published {
    Published { mean, std }
}

/// The paper's numbers (Driess et al., ICRA 2021, §VI-B).
pub mod paper {
    use super::{Published, p};

    /// LGP-feasible skeletons in the test set per length K = 1, 2, 3: (feasible, total).
    pub const TEST_FEASIBLE: [(u32, u32); 3] = [(1048, 2000), (1807, 4000), (1824, 4000)];

    /// Table I: true feasible rate per K = 1, 2, 3 and total.
    pub const TRUE_FEASIBLE: [Published; 4] =
        [p(98.8, 0.3), p(92.9, 0.6), p(94.1, 0.4), p(94.7, 0.3)];
    /// Table I: true infeasible rate per K = 1, 2, 3 and total.
    pub const TRUE_INFEASIBLE: [Published; 4] =
        [p(96.4, 0.2), p(84.8, 0.5), p(87.1, 0.4), p(87.8, 0.3)];

    /// Ranking: top-ranked skeleton feasible; top-ranked is LGP's cheapest; random choice.
    pub const TOP_RANKED_FEASIBLE: Published = p(97.0, 0.4);
    pub const TOP_RANKED_CHEAPEST: Published = p(91.8, 0.4);
    pub const RANDOM_CHOICE: Published = p(43.7, 0.8);

    /// Table II variants, in the paper's row order.
    pub const VARIANTS: [&str; 4] = ["full", "mse", "no_adaptation", "no_recurrent"];
    /// Table II without disturbance: per variant, success per K = 1, 2, 3 and total.
    pub const SUCCESS: [[Published; 4]; 4] = [
        [p(99.9, 0.1), p(90.5, 0.5), p(90.3, 0.5), p(92.5, 0.3)],
        [p(99.7, 0.2), p(90.3, 0.6), p(89.8, 0.7), p(92.2, 0.5)],
        [p(99.9, 0.1), p(90.3, 0.7), p(87.3, 0.8), p(91.3, 0.3)],
        [p(99.3, 0.4), p(40.7, 8.8), p(15.9, 6.6), p(44.1, 5.6)],
    ];
    /// Table II with disturbance (noise std 0.03 on q every step).
    pub const SUCCESS_DISTURBED: [[Published; 4]; 4] = [
        [p(99.9, 0.1), p(88.7, 0.9), p(84.9, 1.6), p(89.7, 1.0)],
        [p(99.7, 0.3), p(87.3, 1.6), p(81.8, 1.0), p(87.9, 0.4)],
        [p(99.9, 0.1), p(87.5, 1.0), p(81.3, 0.6), p(87.8, 0.3)],
        [p(99.4, 0.3), p(34.6, 7.9), p(10.9, 4.9), p(39.8, 4.8)],
    ];

    /// Scene-level success with the skeleton chosen by eq. 6: (no disturbance, disturbance).
    pub const SCENE_SUCCESS: (f64, f64) = (94.2, 93.0);
    pub const SCENE_SUCCESS_STD: (f64, f64) = (0.2, 0.1);
    /// Scene-level success with up to 3 restarts.
    pub const SCENE_SUCCESS_RESTARTS: [Published; 2] = [p(95.5, 0.6), p(95.4, 0.6)];
    /// Mean final distance to the goal in cm: (no disturbance, disturbance).
    pub const FINAL_DISTANCE_CM: [Published; 2] = [p(1.6, 2.1), p(1.9, 2.3)];

    /// LGP-feasible fraction of the test set per K, in percent.
    pub fn test_feasible_percent() -> [f64; 3] {
        TEST_FEASIBLE.map(|(f, n)| 100.0 * f as f64 / n as f64)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn feasible_fractions_match_the_design_doc() {
        let f = super::paper::test_feasible_percent();
        assert!(
            (f[0] - 52.4).abs() < 0.05
                && (f[1] - 45.175).abs() < 0.05
                && (f[2] - 45.6).abs() < 0.05,
            "{f:?}"
        );
    }
}
