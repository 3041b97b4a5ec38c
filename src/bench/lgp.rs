//! `tampkit bench lgp`: the LGP solver on every skeleton of sampled scenes, on one thread;
//! solve times, iterations and the feasible fraction per skeleton length.

use std::collections::BTreeMap;

use super::{SampleArgs, pct, sampled_problems, solve_pair};
use crate::cli_common::ExpArgs;

/// Solve times (ms), feasible count, iterations and evaluations of one skeleton length.
type PerLength = (Vec<f64>, usize, Vec<f64>, Vec<f64>);

pub(super) fn run(exp: &ExpArgs, sample: &SampleArgs) -> u8 {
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
    // Per length: times (ms), feasible count, iterations, evaluations.
    let mut by_k: BTreeMap<usize, PerLength> = Default::default();
    for scene in &rows {
        for sk in &skeletons {
            let (p, sol, ms) = match solve_pair(scene, sk, &cfg) {
                Ok(v) => v,
                Err(code) => return code,
            };
            let e = by_k.entry(sk.actions.len()).or_default();
            e.0.push(ms);
            e.1 += usize::from(sol.status == lgp::solver::Status::Feasible);
            e.2.push(f64::from(sol.iterations));
            e.3.push(f64::from(sol.evaluations));
            if each {
                let fine = p.check_path(&sol.path, 8).min_distance_m;
                println!(
                    "  scene {:>4} [{:.3} {:.3} {:.3} {:.3} {:.3} {:.3}] sk {:>2} {:<40} {:<17} init {} it {:>4} cost {:>8.4} eq {:.1e} ineq {:.1e} {:>8.2} ms  min d at 8× {fine:+.4} m",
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
    println!(
        "lgp benchmark: {n} {split} scenes from {from} × {} skeletons, single thread, T = {}:",
        skeletons.len(),
        cfg.nlp.steps_per_phase
    );
    println!(
        "  {:>3} {:>7} {:>10} {:>12} {:>12} {:>12} {:>10} {:>10}",
        "K", "solves", "feasible", "median ms", "p90 ms", "max ms", "median it", "median ev"
    );
    for (k, (mut t, feas, mut it, mut ev)) in by_k {
        // Iteration and evaluation counts are whole numbers: they print without a fraction.
        println!(
            "  {k:>3} {:>7} {:>9.1}% {:>12.2} {:>12.2} {:>12.2} {:>10} {:>10}",
            t.len(),
            100.0 * feas as f64 / t.len() as f64,
            pct(&mut t, 0.5),
            pct(&mut t, 0.9),
            pct(&mut t, 1.0),
            pct(&mut it, 0.5),
            pct(&mut ev, 0.5)
        );
    }
    0
}
