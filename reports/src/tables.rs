//! The paper's tables computed from a sweep's artifacts (DESIGN.md §10): every cell a mean ±
//! std over the training seeds, beside the paper's number.
//!
//! Definitions (paper §VI-B):
//! - Table I: of the test split's LGP-feasible skeletons, the fraction with z > β (true
//!   feasible); of the infeasible ones, the fraction with z ≤ β (true infeasible); per K.
//! - Ranking: over test scenes with an LGP-feasible skeleton, the fraction whose skeleton of
//!   highest z is feasible, the fraction whose skeleton of highest z is LGP's cheapest, and a
//!   random skeleton's chance of being feasible.
//! - Table II: of the `skeletons` episodes (every LGP-feasible test skeleton), the fraction
//!   that succeeded, per K, per variant, without and with disturbance.
//! - Scene level: of the `scene` (`restarts`) episodes, one per test scene, the fraction that
//!   succeeded.
//! - Final distance: mean ± std (cm) over the `skeletons` episodes of `full` that reached the
//!   end of their last phase (the distance is undefined before).

use std::collections::BTreeMap;

use schemas::episodes::{EpisodeRow, PredictionRow};

use crate::{Published, paper};

/// What one evaluation (one eval artifact) contributes.
#[derive(Debug, Clone)]
pub struct EvalRun {
    pub variant: String,
    pub seed: u32,
    pub mode: String,
    pub disturbance: f64,
    pub episodes: Vec<EpisodeRow>,
    pub predictions: Vec<PredictionRow>,
}

/// One cell: our values over seeds (percent or cm), and the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// One value per seed; empty when the sweep has no run for this cell.
    pub values: Vec<f64>,
    pub paper: Option<Published>,
    /// Episodes (or skeletons, or scenes) behind each value, for the reader.
    pub n: usize,
}

impl Cell {
    pub fn mean(&self) -> f64 {
        if self.values.is_empty() {
            return f64::NAN;
        }
        self.values.iter().sum::<f64>() / self.values.len() as f64
    }
    /// Sample standard deviation over seeds (0 for one seed).
    pub fn std(&self) -> f64 {
        let n = self.values.len();
        if n < 2 {
            return 0.0;
        }
        let m = self.mean();
        (self.values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    }
    /// Ours minus the paper's mean.
    pub fn diff(&self) -> Option<f64> {
        self.paper.map(|p| self.mean() - p.mean)
    }
    /// "93.8 ± 0.4" (or "—" without a value).
    pub fn ours(&self) -> String {
        if self.values.is_empty() || self.mean().is_nan() {
            return "—".into();
        }
        if self.values.len() > 1 {
            format!("{:.1} ± {:.1}", self.mean(), self.std())
        } else {
            format!("{:.1}", self.mean())
        }
    }
    pub fn paper_text(&self) -> String {
        self.paper
            .map_or_else(|| "—".into(), |p| format!("{:.1} ± {:.1}", p.mean, p.std))
    }
    pub fn diff_text(&self) -> String {
        match self.diff() {
            Some(d) if d.is_finite() => format!("{d:+.1}"),
            _ => "—".into(),
        }
    }
}

/// A table: rows × columns of cells.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub id: &'static str,
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<(String, Vec<Cell>)>,
}

fn pct(num: usize, den: usize) -> f64 {
    if den == 0 {
        f64::NAN
    } else {
        100.0 * num as f64 / den as f64
    }
}

/// The columns of a per-K table.
fn k_columns() -> Vec<String> {
    vec![
        "K = 1".into(),
        "K = 2".into(),
        "K = 3".into(),
        "total".into(),
    ]
}

/// Rate per K = 1, 2, 3 and in total of the items for which `hit` holds.
fn rates_by_k<T>(
    items: &[T],
    length: impl Fn(&T) -> u32,
    hit: impl Fn(&T) -> bool,
) -> ([f64; 4], [usize; 4]) {
    let (mut num, mut den) = ([0usize; 4], [0usize; 4]);
    for x in items {
        let k = (length(x) as usize).clamp(1, 3) - 1;
        den[k] += 1;
        den[3] += 1;
        if hit(x) {
            num[k] += 1;
            num[3] += 1;
        }
    }
    (std::array::from_fn(|i| pct(num[i], den[i])), den)
}

/// Cells over seeds: `per_seed` gives each seed's 4 values and counts.
fn k_cells(per_seed: &[([f64; 4], [usize; 4])], paper: Option<&[Published; 4]>) -> Vec<Cell> {
    (0..4)
        .map(|i| Cell {
            values: per_seed
                .iter()
                .map(|(v, _)| v[i])
                .filter(|v| !v.is_nan())
                .collect(),
            paper: paper.map(|p| p[i]),
            n: per_seed.first().map_or(0, |(_, n)| n[i]),
        })
        .collect()
}

/// One training run's predictions (the first eval of that variant and seed has them; every
/// eval of the same model has the same).
fn predictions_by_model(runs: &[EvalRun]) -> BTreeMap<(String, u32), &[PredictionRow]> {
    let mut out: BTreeMap<(String, u32), &[PredictionRow]> = BTreeMap::new();
    for r in runs.iter().filter(|r| !r.predictions.is_empty()) {
        out.entry((r.variant.clone(), r.seed))
            .or_insert(&r.predictions);
    }
    out
}

fn variant_index(v: &str) -> Option<usize> {
    paper::VARIANTS.iter().position(|p| *p == v)
}

/// The variants present, in the paper's order, then any other.
fn variants(runs: &[EvalRun]) -> Vec<String> {
    let mut v: Vec<String> = runs
        .iter()
        .filter(|r| r.variant != "lgp")
        .map(|r| r.variant.clone())
        .collect();
    v.sort_by_key(|x| (variant_index(x).unwrap_or(99), x.clone()));
    v.dedup();
    v
}

/// Table I per variant: true feasible and true infeasible rates.
pub fn table_one(runs: &[EvalRun]) -> Table {
    let preds = predictions_by_model(runs);
    let mut rows = Vec::new();
    for v in variants(runs) {
        let seeds: Vec<&[PredictionRow]> = preds
            .iter()
            .filter(|((var, _), _)| *var == v)
            .map(|(_, p)| *p)
            .collect();
        if seeds.is_empty() {
            continue;
        }
        let paper_row = v == "full";
        let tf: Vec<_> = seeds
            .iter()
            .map(|p| {
                let f: Vec<&PredictionRow> = p.iter().filter(|r| r.lgp_feasible).collect();
                rates_by_k(&f, |r| r.length, |r| r.z > r.beta)
            })
            .collect();
        let ti: Vec<_> = seeds
            .iter()
            .map(|p| {
                let f: Vec<&PredictionRow> = p.iter().filter(|r| !r.lgp_feasible).collect();
                rates_by_k(&f, |r| r.length, |r| r.z <= r.beta)
            })
            .collect();
        rows.push((
            format!("{v}: true feasible"),
            k_cells(&tf, paper_row.then_some(&paper::TRUE_FEASIBLE)),
        ));
        rows.push((
            format!("{v}: true infeasible"),
            k_cells(&ti, paper_row.then_some(&paper::TRUE_INFEASIBLE)),
        ));
    }
    Table {
        id: "table1",
        title: "Table I: feasibility prediction on the test split [%]".into(),
        columns: k_columns(),
        rows,
    }
}

/// Ranking accuracy per variant.
pub fn ranking(runs: &[EvalRun]) -> Table {
    let preds = predictions_by_model(runs);
    let mut rows = Vec::new();
    for v in variants(runs) {
        let mut per_seed: Vec<[f64; 3]> = Vec::new();
        let mut scenes_n = 0;
        for ((var, _), p) in &preds {
            if *var != v {
                continue;
            }
            let mut by_scene: BTreeMap<(&str, u32), Vec<&PredictionRow>> = BTreeMap::new();
            for r in p.iter() {
                by_scene.entry((&r.split, r.scene)).or_default().push(r);
            }
            let (mut top_ok, mut top_cheapest, mut random, mut n) =
                (0usize, 0usize, 0.0f64, 0usize);
            for rs in by_scene.values() {
                let feasible = rs.iter().filter(|r| r.lgp_feasible).count();
                if feasible == 0 {
                    continue;
                }
                n += 1;
                let top = rs
                    .iter()
                    .max_by(|a, b| a.z.total_cmp(&b.z))
                    .expect("a skeleton");
                let cheapest = rs
                    .iter()
                    .filter(|r| r.lgp_feasible)
                    .min_by(|a, b| a.lgp_cost.total_cmp(&b.lgp_cost))
                    .expect("a feasible skeleton");
                top_ok += usize::from(top.lgp_feasible);
                top_cheapest += usize::from(top.skeleton == cheapest.skeleton);
                random += feasible as f64 / rs.len() as f64;
            }
            scenes_n = n;
            per_seed.push([
                pct(top_ok, n),
                pct(top_cheapest, n),
                if n == 0 {
                    f64::NAN
                } else {
                    100.0 * random / n as f64
                },
            ]);
        }
        if per_seed.is_empty() {
            continue;
        }
        let full = v == "full";
        let published = [
            paper::TOP_RANKED_FEASIBLE,
            paper::TOP_RANKED_CHEAPEST,
            paper::RANDOM_CHOICE,
        ];
        rows.push((
            v.clone(),
            (0..3)
                .map(|i| Cell {
                    values: per_seed
                        .iter()
                        .map(|s| s[i])
                        .filter(|x| !x.is_nan())
                        .collect(),
                    paper: full.then_some(published[i]),
                    n: scenes_n,
                })
                .collect(),
        ));
    }
    Table {
        id: "ranking",
        title: "Ranking of skeletons by z on the test scenes with a feasible skeleton [%]".into(),
        columns: vec![
            "top-ranked feasible".into(),
            "top-ranked is LGP's cheapest".into(),
            "random choice feasible".into(),
        ],
        rows,
    }
}

/// Table II: success per K for each variant, without and with disturbance (and the open-loop
/// replay of the LGP paths, the simulator's own ceiling, when the sweep has it).
pub fn table_two(runs: &[EvalRun]) -> Table {
    let mut rows = Vec::new();
    let disturbances: Vec<bool> = vec![false, true];
    for disturbed in disturbances {
        let mut names = variants(runs);
        names.insert(0, "lgp".into());
        for v in names {
            let seeds: Vec<&EvalRun> = runs
                .iter()
                .filter(|r| {
                    r.variant == v
                        && (r.disturbance > 0.0) == disturbed
                        && (r.mode == "skeletons" || (v == "lgp" && r.mode == "open_loop"))
                })
                .collect();
            if seeds.is_empty() {
                continue;
            }
            let per: Vec<_> = seeds
                .iter()
                .map(|r| rates_by_k(&r.episodes, |e| e.length, |e| e.success))
                .collect();
            let published = variant_index(&v).map(|i| {
                if disturbed {
                    &paper::SUCCESS_DISTURBED[i]
                } else {
                    &paper::SUCCESS[i]
                }
            });
            let label = if v == "lgp" {
                "LGP paths, open loop".to_string()
            } else {
                v.clone()
            };
            rows.push((
                format!(
                    "{label} ({})",
                    if disturbed {
                        "disturbance"
                    } else {
                        "no disturbance"
                    }
                ),
                k_cells(&per, published),
            ));
        }
    }
    Table {
        id: "table2",
        title: "Table II: success rates in physics, every LGP-feasible test skeleton [%]".into(),
        columns: k_columns(),
        rows,
    }
}

/// Scene-level success (eq. 6), without and with restarts and disturbance, and in Fig. 3's
/// switching scenario (which the paper shows and does not count).
pub fn scene_level(runs: &[EvalRun]) -> Table {
    let mut rows = Vec::new();
    for v in variants(runs) {
        let cell = |mode: &str, disturbed: bool, paper: Option<Published>| {
            let seeds: Vec<&EvalRun> = runs
                .iter()
                .filter(|r| r.variant == v && r.mode == mode && (r.disturbance > 0.0) == disturbed)
                .collect();
            Cell {
                values: seeds
                    .iter()
                    .map(|r| {
                        pct(
                            r.episodes.iter().filter(|e| e.success).count(),
                            r.episodes.len(),
                        )
                    })
                    .filter(|x| !x.is_nan())
                    .collect(),
                paper: if v == "full" { paper } else { None },
                n: seeds.first().map_or(0, |r| r.episodes.len()),
            }
        };
        let p = |m: f64, s: f64| Some(Published { mean: m, std: s });
        let cells = vec![
            cell(
                "scene",
                false,
                p(paper::SCENE_SUCCESS.0, paper::SCENE_SUCCESS_STD.0),
            ),
            cell(
                "scene",
                true,
                p(paper::SCENE_SUCCESS.1, paper::SCENE_SUCCESS_STD.1),
            ),
            cell("restarts", false, Some(paper::SCENE_SUCCESS_RESTARTS[0])),
            cell("restarts", true, Some(paper::SCENE_SUCCESS_RESTARTS[1])),
            cell("switching", false, None),
            cell("switching", true, None),
        ];
        if cells.iter().any(|c| !c.values.is_empty()) {
            rows.push((v.clone(), cells));
        }
    }
    Table {
        id: "scenes",
        title: "Scene-level success, the skeleton chosen by eq. 6 [%]".into(),
        columns: vec![
            "no disturbance".into(),
            "disturbance".into(),
            "restarts, no disturbance".into(),
            "restarts, disturbance".into(),
            "switching (Fig. 3), no disturbance".into(),
            "switching (Fig. 3), disturbance".into(),
        ],
        rows,
    }
}

/// Mean and std of the final distance (cm) of the episodes that reached their end.
pub fn final_distance(runs: &[EvalRun]) -> Table {
    let mut rows = Vec::new();
    for v in variants(runs) {
        let mut cells = Vec::new();
        for disturbed in [false, true] {
            let d: Vec<f64> = runs
                .iter()
                .filter(|r| {
                    r.variant == v && r.mode == "skeletons" && (r.disturbance > 0.0) == disturbed
                })
                .flat_map(|r| r.episodes.iter())
                .map(|e| 100.0 * e.final_distance_m)
                .filter(|x| x.is_finite())
                .collect();
            let published =
                (v == "full").then_some(paper::FINAL_DISTANCE_CM[usize::from(disturbed)]);
            let (m, s) = mean_std(&d);
            cells.push(Cell {
                values: if d.is_empty() { vec![] } else { vec![m] },
                paper: published,
                n: d.len(),
            });
            cells.push(Cell {
                values: if d.is_empty() { vec![] } else { vec![s] },
                paper: published.map(|p| Published {
                    mean: p.std,
                    std: 0.0,
                }),
                n: d.len(),
            });
        }
        if cells.iter().any(|c| !c.values.is_empty()) {
            rows.push((v.clone(), cells));
        }
    }
    Table {
        id: "distance",
        title: "Final distance to the goal of the episodes that reached the end [cm], over all their episodes".into(),
        columns: vec![
            "mean".into(),
            "std".into(),
            "mean, disturbance".into(),
            "std, disturbance".into(),
        ],
        rows,
    }
}

pub fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let s = if v.len() > 1 {
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    } else {
        0.0
    };
    (m, s)
}

/// The feasible fraction of the evaluated split's skeletons per K, beside the paper's test set.
pub fn data_calibration(runs: &[EvalRun]) -> Table {
    let preds = predictions_by_model(runs);
    let mut rows = Vec::new();
    if let Some(p) = preds.values().next() {
        let (r, n) = rates_by_k(p, |x| x.length, |x| x.lgp_feasible);
        let ours: [f64; 3] = [r[0], r[1], r[2]];
        let theirs = paper::test_feasible_percent();
        rows.push((
            "LGP-feasible skeletons".into(),
            (0..3)
                .map(|i| Cell {
                    values: vec![ours[i]],
                    paper: Some(Published {
                        mean: theirs[i],
                        std: 0.0,
                    }),
                    n: n[i],
                })
                .collect(),
        ));
    }
    Table {
        id: "data",
        title: "The data: LGP-feasible skeletons of the evaluated split [%]".into(),
        columns: vec!["K = 1".into(), "K = 2".into(), "K = 3".into()],
        rows,
    }
}

/// Every table of a report, in order.
pub fn all(runs: &[EvalRun]) -> Vec<Table> {
    vec![
        data_calibration(runs),
        table_one(runs),
        ranking(runs),
        table_two(runs),
        scene_level(runs),
        final_distance(runs),
    ]
    .into_iter()
    .filter(|t| !t.rows.is_empty())
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(scene: u32, length: u32, success: bool, d: f64) -> EpisodeRow {
        EpisodeRow {
            split: "test".into(),
            scene,
            skeleton: length,
            length,
            actions: String::new(),
            lgp_feasible: true,
            variant: "full".into(),
            train_seed: 0,
            disturbance: 0.0,
            mode: "skeletons".into(),
            success,
            final_distance_m: d,
            phases_completed: length,
            steps: 10,
            switches: 0,
            restarts: 0,
            z: 0.5,
            goal_pressed: false,
            failure: String::new(),
        }
    }

    fn prediction(scene: u32, skeleton: u32, feasible: bool, cost: f64, z: f64) -> PredictionRow {
        PredictionRow {
            split: "test".into(),
            scene,
            skeleton,
            length: 1 + skeleton % 3,
            lgp_feasible: feasible,
            lgp_cost: cost,
            z_star: 0.0,
            z,
            v_bar: 0.0,
            beta: 0.25,
        }
    }

    fn run(seed: u32, successes: [bool; 4]) -> EvalRun {
        EvalRun {
            variant: "full".into(),
            seed,
            mode: "skeletons".into(),
            disturbance: 0.0,
            episodes: vec![
                episode(0, 1, successes[0], 0.01),
                episode(0, 2, successes[1], 0.03),
                episode(1, 2, successes[2], f64::NAN),
                episode(1, 3, successes[3], 0.05),
            ],
            predictions: vec![
                // Scene 0: the top z (0.9) is feasible but not the cheapest.
                prediction(0, 0, true, 2.0, 0.9),
                prediction(0, 1, true, 1.0, 0.8),
                prediction(0, 2, false, f64::INFINITY, 0.1),
                // Scene 1: the top z (0.7) is infeasible.
                prediction(1, 3, false, f64::INFINITY, 0.7),
                prediction(1, 4, true, 1.5, 0.2),
            ],
        }
    }

    /// Claimed: Table II's cells are the success fractions per K and in total, mean ± std
    /// over seeds; flipping one episode moves its cells by 100/n; Table I and the ranking
    /// count what their definitions say.
    #[test]
    fn cells_are_the_fractions_their_definitions_say() {
        let runs = vec![
            run(0, [true, true, false, true]),
            run(1, [true, false, false, true]),
        ];
        let t = table_two(&runs);
        let (label, cells) = &t.rows[0];
        assert!(label.starts_with("full"), "{label}");
        assert_eq!(cells[0].values, vec![100.0, 100.0]);
        assert_eq!(cells[1].values, vec![50.0, 0.0]);
        assert_eq!(cells[2].values, vec![100.0, 100.0]);
        assert_eq!(cells[3].values, vec![75.0, 50.0]);
        assert!((cells[3].std() - (2.0f64 * 12.5 * 12.5).sqrt()).abs() < 1e-9);
        assert_eq!(cells[3].diff(), Some(62.5 - 92.5));
        let mut flipped = runs.clone();
        flipped[1].episodes[1].success = true;
        let f = table_two(&flipped);
        assert_eq!(f.rows[0].1[1].values, vec![50.0, 50.0]);
        assert_eq!(f.rows[0].1[3].values, vec![75.0, 75.0]);
        // Table I at β = 0.25: feasible z 0.9, 0.8, 0.2 → 2 of 3; infeasible 0.1, 0.7 → 1 of 2.
        let t1 = table_one(&runs);
        assert!((t1.rows[0].1[3].mean() - 200.0 / 3.0).abs() < 1e-9);
        assert_eq!(t1.rows[1].1[3].mean(), 50.0);
        let r = ranking(&runs);
        let cells = &r.rows[0].1;
        assert_eq!(
            cells[0].mean(),
            50.0,
            "top-ranked feasible in 1 of 2 scenes"
        );
        assert_eq!(cells[1].mean(), 0.0, "top-ranked cheapest in neither");
        assert!((cells[2].mean() - 100.0 * (2.0 / 3.0 + 0.5) / 2.0).abs() < 1e-9);
        // Scene level: each mode's and disturbance's column, the switching scenario's too.
        let mode = |m: &str, d: f64, s: [bool; 4]| EvalRun {
            mode: m.into(),
            disturbance: d,
            ..run(0, s)
        };
        let s = scene_level(&[
            mode("scene", 0.0, [true, false, false, false]),
            mode("restarts", 0.03, [true, true, true, false]),
            mode("switching", 0.0, [true, true, false, false]),
            mode("switching", 0.03, [true, false, true, true]),
        ]);
        let means: Vec<f64> = s.rows[0].1.iter().map(|c| c.mean()).collect();
        assert_eq!(means.len(), s.columns.len());
        assert_eq!(
            [means[0], means[3], means[4], means[5]],
            [25.0, 75.0, 50.0, 75.0]
        );
        assert!(means[1].is_nan() && means[2].is_nan(), "{means:?}");
        // The final distance: the finite ones of both seeds, in cm.
        let d = final_distance(&runs);
        let (m, _) = mean_std(&[1.0, 3.0, 5.0, 1.0, 3.0, 5.0]);
        assert!((d.rows[0].1[0].mean() - m).abs() < 1e-9);
    }
}
