//! `tampkit bench lgp`: the LGP solver on every skeleton of sampled scenes, on one thread;
//! solve times, iterations and the feasible fraction per skeleton length.

use std::collections::BTreeMap;

use super::{SampleArgs, against_exp, pct, sampled_problems, solve_pair};
use crate::cli_common::ExpArgs;

/// Solve times (ms), feasible count, iterations and evaluations of one skeleton length.
type PerLength = (Vec<f64>, usize, Vec<f64>, Vec<f64>);

/// One arm of the benchmark: a label, the LGP settings, per-length statistics and each pair's
/// cost (None where infeasible), in pair order.
struct Arm {
    label: String,
    cfg: lgp_stage::LgpConfig,
    by_k: BTreeMap<usize, PerLength>,
    costs: Vec<Option<f64>>,
}

/// `against`: `lgp.KEY=VALUE` overrides of a second configuration, solved on the same pairs
/// right after the first (interleaved, so that the machine's drift falls on both alike);
/// both tables are printed, then how the two disagree: feasibility, V₁* and the cheapest
/// skeleton per scene.
pub(super) fn run(exp: &ExpArgs, sample: &SampleArgs, against: &[String]) -> u8 {
    let SampleArgs {
        scenes: n,
        ref split,
        from,
        each,
    } = *sample;
    let (_, cfg, skeletons, rows) = match sampled_problems(exp, from, n, split) {
        Ok(v) => v,
        Err(code) => return code,
    };
    let arm = |label: String, cfg| Arm {
        label,
        cfg,
        by_k: BTreeMap::new(),
        costs: Vec::new(),
    };
    let mut arms = vec![arm("base".into(), cfg)];
    if !against.is_empty() {
        let alt = match against_exp(exp, against, "lgp", "") {
            Ok(alt) => alt,
            Err(code) => return code,
        };
        match sampled_problems(&alt, from, n, split) {
            Ok((_, cfg, _, _)) => arms.push(arm(against.join(" "), cfg)),
            Err(code) => {
                eprintln!("  (in the --against configuration: {})", against.join(" "));
                return code;
            }
        }
    }
    for scene in &rows {
        for sk in &skeletons {
            for a in arms.iter_mut() {
                let (p, sol, ms) = match solve_pair(scene, sk, &a.cfg) {
                    Ok(v) => v,
                    Err(code) => return code,
                };
                let feasible = sol.status == lgp::solver::Status::Feasible;
                let e = a.by_k.entry(sk.actions.len()).or_default();
                e.0.push(ms);
                e.1 += usize::from(feasible);
                e.2.push(f64::from(sol.iterations));
                e.3.push(f64::from(sol.evaluations));
                a.costs.push(feasible.then_some(sol.cost));
                if each {
                    let fine = p.check_path(&sol.path, 8).min_distance_m;
                    println!(
                        "  {} scene {:>4} [{:.3} {:.3} {:.3} {:.3} {:.3} {:.3}] sk {:>2} {:<40} {:<17} init {} it {:>4} cost {:>8.4} eq {:.1e} ineq {:.1e} {:>8.2} ms  min d at 8× {fine:+.4} m",
                        a.label,
                        scene.scene,
                        scene.goal_x_m,
                        scene.goal_y_m,
                        scene.stick_x_m,
                        scene.stick_y_m,
                        scene.stick_yaw_rad,
                        scene.stick_length_m,
                        sk.skeleton,
                        sk.actions.join(" "),
                        sol.status.as_str(),
                        sol.init,
                        sol.iterations,
                        sol.cost,
                        sol.eq_violation,
                        sol.ineq_violation,
                        ms
                    );
                }
            }
        }
    }
    for a in &mut arms {
        println!(
            "lgp benchmark ({}): {n} {split} scenes from {from} × {} skeletons, single thread, T = {}:",
            a.label,
            skeletons.len(),
            a.cfg.nlp.steps_per_phase
        );
        println!(
            "  {:>3} {:>7} {:>10} {:>12} {:>12} {:>12} {:>10} {:>10}",
            "K", "solves", "feasible", "median ms", "p90 ms", "max ms", "median it", "median ev"
        );
        for (k, (t, feas, it, ev)) in a.by_k.iter_mut() {
            // Iteration and evaluation counts are whole numbers: they print without a fraction.
            println!(
                "  {k:>3} {:>7} {:>9.1}% {:>12.2} {:>12.2} {:>12.2} {:>10} {:>10}",
                t.len(),
                100.0 * *feas as f64 / t.len() as f64,
                pct(t, 0.5),
                pct(t, 0.9),
                pct(t, 1.0),
                pct(it, 0.5),
                pct(ev, 0.5)
            );
        }
    }
    if let [base, alt] = &arms[..] {
        compare(base, alt, skeletons.len());
    }
    0
}

/// How the second arm's solutions differ from the first's on the same pairs.
fn compare(base: &Arm, alt: &Arm, per_scene: usize) {
    let pairs = base.costs.len();
    let only = |a: &Arm, b: &Arm| {
        a.costs
            .iter()
            .zip(&b.costs)
            .filter(|(x, y)| x.is_some() && y.is_none())
            .count()
    };
    let rel: Vec<f64> = base
        .costs
        .iter()
        .zip(&alt.costs)
        .filter_map(|(b, a)| Some((a.as_ref()? - b.as_ref()?) / b.as_ref()?.abs()))
        .collect();
    let changed = rel.iter().filter(|r| r.abs() > 0.01).count();
    let cheaper = rel.iter().filter(|r| **r < -1e-9).count();
    let both = rel.len();
    let mut abs: Vec<f64> = rel.iter().map(|r| r.abs()).collect();
    // The cheapest feasible skeleton of each scene (its index among the scene's skeletons).
    let cheapest = |costs: &[Option<f64>]| -> Vec<Option<usize>> {
        costs
            .chunks(per_scene)
            .map(|c| {
                c.iter()
                    .enumerate()
                    .filter_map(|(k, v)| Some((k, (*v)?)))
                    .min_by(|x, y| x.1.total_cmp(&y.1))
                    .map(|m| m.0)
            })
            .collect()
    };
    let (cb, ca) = (cheapest(&base.costs), cheapest(&alt.costs));
    let scenes = cb
        .iter()
        .zip(&ca)
        .filter(|(b, a)| b.is_some() || a.is_some())
        .count();
    let differ = cb.iter().zip(&ca).filter(|(b, a)| b != a).count();
    println!(
        "{} against {} on the same {pairs} pairs:",
        alt.label, base.label
    );
    println!(
        "  feasible only with {}: {}, only with {}: {}",
        alt.label,
        only(alt, base),
        base.label,
        only(base, alt)
    );
    println!(
        "  V1* of the {both} pairs feasible in both: |relative change| median {:.2e}, p90 {:.2e}, max {:.2e}; {changed} change by more than 1 %, {cheaper} are cheaper",
        pct(&mut abs, 0.5),
        pct(&mut abs, 0.9),
        pct(&mut abs, 1.0)
    );
    println!(
        "  cheapest feasible skeleton differs in {differ} of the {scenes} scenes that have one"
    );
}
