//! `tampkit bench mpc`: the MPC's one-step solve and noisy rollouts on the LGP solutions of
//! sampled scenes, on one thread, optionally against a second `[mpc]` configuration.

use super::{SampleArgs, against_exp, pct, sampled_problems, solve_pair};
use crate::cli_common::{ExpArgs, plan_of};

/// One configuration's measurements in `bench mpc`.
struct Arm {
    label: String,
    cfg: mpc_stage::MpcStageConfig,
    prepare_ms: Vec<f64>,
    rollout_ms: Vec<f64>,
    step_ms: Vec<f64>,
    sqp_iterations: Vec<f64>,
    deviations: Vec<f64>,
    rollouts: usize,
    completed: usize,
    /// Feasible pairs whose cost-to-go was not positive definite.
    not_pd: usize,
    /// KODP checks per feasible pair and noise level ([`KodpChecks`]).
    kodp: KodpChecks,
    /// Per noise level: the relative errors of the predicted tail-cost change (+∞: failed),
    /// each with its pair's tilt.
    kodp_errors: Vec<Vec<(f64, f64)>>,
    /// Per noise level: the errors as a fraction of V_t (+∞: failed).
    kodp_value_errors: Vec<Vec<f64>>,
    /// The cost-to-go's tilt per pair.
    tilts: Vec<f64>,
    /// Steps that took the Gauss–Newton block ([`mpc::kodp::KodpConfig::curvature`]), and all.
    gauss_newton_steps: (usize, usize),
}

/// `--kodp N --kodp-noise STD…`: N checks of the cost-to-go against re-optimisation per
/// feasible pair and noise level.
#[derive(Debug, Clone, Default)]
pub(super) struct KodpChecks {
    pub(super) per_pair: usize,
    pub(super) noise: Vec<f64>,
}

impl Arm {
    fn new(label: String, cfg: mpc_stage::MpcStageConfig, kodp: KodpChecks) -> Self {
        Arm {
            kodp_errors: vec![Vec::new(); kodp.noise.len()],
            kodp_value_errors: vec![Vec::new(); kodp.noise.len()],
            kodp,
            label,
            cfg,
            prepare_ms: Vec::new(),
            rollout_ms: Vec::new(),
            step_ms: Vec::new(),
            sqp_iterations: Vec::new(),
            deviations: Vec::new(),
            rollouts: 0,
            completed: 0,
            not_pd: 0,
            tilts: Vec::new(),
            gauss_newton_steps: (0, 0),
        }
    }

    /// Prepares one feasible pair and runs its rollouts; Err is an error message.
    fn run(
        &mut self,
        scene: &schemas::scenes::SceneRow,
        sk: &schemas::skeletons::SkeletonRow,
        row: &schemas::solutions::SolutionRow,
        cfg: &lgp_stage::LgpConfig,
        each: bool,
    ) -> Result<(), String> {
        let t0 = std::time::Instant::now();
        let pre = match mpc_stage::prepare(scene, sk, row, cfg, &self.cfg)? {
            Ok(pre) => pre,
            Err(reason) => {
                eprintln!(
                    "  {}scene {} skeleton {}: {reason}",
                    self.prefix(),
                    scene.scene,
                    sk.skeleton
                );
                self.not_pd += 1;
                return Ok(());
            }
        };
        self.prepare_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        self.tilts.push(pre.ctg.tilt);
        self.gauss_newton_steps.0 += pre.ctg.gauss_newton_steps;
        self.gauss_newton_steps.1 += pre.solution.path.len();
        for (i, &std) in self.kodp.noise.iter().enumerate() {
            let checks = mpc::kodp::check_tail_predictions(
                &pre.problem,
                &pre.solution,
                &pre.ctg,
                &cfg.solver,
                std,
                self.kodp.per_pair,
                mpc_stage::rollout_seed(scene, sk.skeleton, 1_000_000 + i as u32),
            );
            self.kodp_errors[i].extend(checks.iter().map(|c| (c.relative_error(), pre.ctg.tilt)));
            self.kodp_value_errors[i].extend(checks.iter().map(|c| c.error_of_value()));
        }
        let diagnosis = if each {
            diagnosis(&pre, &self.cfg.mpc)
        } else {
            String::new()
        };
        for k in 0..self.cfg.rollouts as u32 {
            let t0 = std::time::Instant::now();
            let r = mpc::onestep::rollout(
                &pre.problem,
                &pre.solution.path,
                &pre.ctg,
                &pre.steps,
                self.cfg.noise_std,
                mpc_stage::rollout_seed(scene, sk.skeleton, k),
                &self.cfg.mpc,
            );
            self.rollout_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            self.step_ms.extend_from_slice(&r.step_ms);
            self.sqp_iterations
                .extend(r.steps.iter().map(|(_, s)| s.sqp_iterations as f64));
            let s = mpc_stage::rollout_row(scene, sk.skeleton, k, self.cfg.noise_std, &pre, &r);
            self.rollouts += 1;
            self.completed += usize::from(s.completed);
            self.deviations.push(s.max_deviation_rad);
            if each || !s.completed {
                println!(
                    "  {}scene {:>4} sk {:>2} {:<40} rollout {k}: {} final touch {:.2} mm, eq {:.1e}, ineq {:.1e}, interior {:.1e}, deviation {:.2e} rad, cost {:.4} (nominal {:.4}){diagnosis}",
                    self.prefix(),
                    scene.scene,
                    sk.skeleton,
                    sk.actions.join(" "),
                    if s.completed {
                        "completed"
                    } else {
                        "NOT COMPLETED"
                    },
                    s.final_touch_m * 1e3,
                    s.max_eq_violation,
                    s.max_ineq_violation,
                    s.max_interior_violation,
                    s.max_deviation_rad,
                    s.cost,
                    s.nominal_cost
                );
            }
        }
        Ok(())
    }

    fn prefix(&self) -> String {
        if self.label.is_empty() {
            String::new()
        } else {
            format!("[{}] ", self.label)
        }
    }

    fn summary(&mut self) {
        let steps = self.step_ms.len();
        // The steps that ran out of SQP iterations and their share of the time (before sorting).
        let max_sqp = self.cfg.mpc.max_sqp as f64;
        let capped: f64 = self
            .sqp_iterations
            .iter()
            .zip(&self.step_ms)
            .filter(|(k, _)| **k >= max_sqp)
            .map(|(_, ms)| ms)
            .sum();
        let n_capped = self
            .sqp_iterations
            .iter()
            .filter(|k| **k >= max_sqp)
            .count();
        let all_ms: f64 = self.step_ms.iter().sum();
        if !self.label.is_empty() {
            println!(" {}:", self.label);
        }
        println!(
            "  rollouts {}, completed {} ({:.1}%)",
            self.rollouts,
            self.completed,
            100.0 * self.completed as f64 / self.rollouts.max(1) as f64
        );
        println!(
            "  one-step solve: median {:.3} ms, p90 {:.3} ms, max {:.3} ms over {steps} steps",
            pct(&mut self.step_ms, 0.5),
            pct(&mut self.step_ms, 0.9),
            pct(&mut self.step_ms, 1.0)
        );
        let mean_sqp = self.sqp_iterations.iter().sum::<f64>() / steps.max(1) as f64;
        println!(
            "  SQP iterations per step: median {}, p90 {}, mean {mean_sqp:.2}, max {}",
            pct(&mut self.sqp_iterations, 0.5),
            pct(&mut self.sqp_iterations, 0.9),
            pct(&mut self.sqp_iterations, 1.0)
        );
        println!(
            "  steps at max_sqp ({max_sqp}): {n_capped}, {:.1}% of the one-step time",
            100.0 * capped / all_ms.max(1e-300)
        );
        println!(
            "  refine + cost-to-go per feasible pair: median {:.2} ms, p90 {:.2} ms",
            pct(&mut self.prepare_ms, 0.5),
            pct(&mut self.prepare_ms, 0.9)
        );
        println!("  rollout: median {:.2} ms", pct(&mut self.rollout_ms, 0.5));
        let within = self.deviations.iter().filter(|d| **d <= 1e-3).count();
        println!(
            "  largest deviation from the path per rollout: median {:.2e} rad, max {:.2e} rad; within 1e-3 rad: {within} of {}",
            pct(&mut self.deviations, 0.5),
            pct(&mut self.deviations, 1.0),
            self.deviations.len()
        );
        if self.not_pd > 0 {
            println!("  cost-to-go not positive definite: {} pairs", self.not_pd);
        }
        println!(
            "  cost-to-go tilt per pair: median {:.1e}, p90 {:.1e}, max {:.1e}; steps on the Gauss–Newton block: {} of {}",
            pct(&mut self.tilts, 0.5),
            pct(&mut self.tilts, 0.9),
            pct(&mut self.tilts, 1.0),
            self.gauss_newton_steps.0,
            self.gauss_newton_steps.1
        );
        for (std, errors) in self.kodp.noise.iter().zip(&mut self.kodp_value_errors) {
            println!(
                "  KODP at noise std {std}: error as a fraction of the tail cost V_t median {:.1e}, p90 {:.1e}, p99 {:.1e}",
                pct(errors, 0.5),
                pct(errors, 0.9),
                pct(errors, 0.99)
            );
        }
        for (std, errors) in self.kodp.noise.iter().zip(&self.kodp_errors) {
            // Every check, then split by the pair's tilt: a path far from stationary is not
            // the optimum the quadratic model expands around.
            for (what, keep) in [
                ("all pairs", &(|_: f64| true) as &dyn Fn(f64) -> bool),
                ("pairs with tilt ≤ 1e-3", &|t: f64| t <= 1e-3),
                ("pairs with tilt > 1e-3", &|t: f64| t > 1e-3),
            ] {
                let mut e: Vec<f64> = errors
                    .iter()
                    .filter(|(_, t)| keep(*t))
                    .map(|(e, _)| *e)
                    .collect();
                let failed = e.iter().filter(|e| e.is_infinite()).count();
                let n = e.len();
                if n == 0 {
                    continue;
                }
                println!(
                    "  KODP at noise std {std}, {what}: {n} perturbations, {failed} re-optimisations failed (counted as +inf); relative error of the predicted tail-cost change median {:.3}, p90 {:.3}; within 15 %: {:.1}%",
                    pct(&mut e, 0.5),
                    pct(&mut e, 0.9),
                    100.0 * e.iter().filter(|e| **e <= 0.15).count() as f64 / n as f64
                );
            }
        }
    }

    fn total_s(&self) -> f64 {
        (self.prepare_ms.iter().sum::<f64>() + self.rollout_ms.iter().sum::<f64>()) / 1e3
    }
}

/// What a noiseless rollout leaves the path for: the refined solution's stationarity
/// ‖∇L‖∞, the cost-to-go's tilt, and the largest one-step deviation from x*_t when started at
/// the nominal x*_{t−1} (no accumulation).
fn diagnosis(pre: &mpc_stage::Prepared, cfg: &mpc::onestep::MpcConfig) -> String {
    let (gl, _) = lgp::solver::lagrangian_gradient(
        &pre.problem,
        &pre.solution.path,
        &pre.solution.multipliers,
    );
    let grad_l = gl
        .iter()
        .flat_map(|x| x.iter())
        .fold(0.0f64, |m, a| m.max(a.abs()));
    let path = &pre.solution.path;
    let (mut open_loop, mut worst_t) = (0.0f64, 0);
    for t in 1..=path.len() {
        let tail = mpc::onestep::Tail::of(&pre.ctg, path, t);
        let r = mpc::onestep::one_step(
            &pre.problem,
            t,
            pre.problem.prev(path, t),
            &path[t - 1],
            &tail,
            &pre.steps[t - 1],
            cfg,
        );
        let d = (r.x - path[t - 1]).rows(0, world::DOF).amax();
        if d > open_loop {
            (open_loop, worst_t) = (d, t);
        }
    }
    format!(
        ", |∇L| {grad_l:.1e}, tilt {:.1e}, open-loop step deviation {open_loop:.1e} rad (t {worst_t})",
        pre.ctg.tilt
    )
}

/// The resolved `[mpc]` settings of an experiment's plan.
fn mpc_config(exp: &ExpArgs, plan: &pipeline::plan::Plan) -> Result<mpc_stage::MpcStageConfig, u8> {
    let Some(mc) = plan.index("mpc").map(|i| plan.stages[i].config.clone()) else {
        eprintln!(
            "error: {}: the experiment needs an [mpc] section for this benchmark",
            exp.experiment.display()
        );
        return Err(2);
    };
    mpc_stage::MpcStageConfig::from_config(&mc).map_err(|e| {
        eprintln!("error: {e}");
        2
    })
}

/// `against`: `mpc.KEY=VALUE` overrides of a second configuration, run on the same pairs in
/// the same process, the two interleaved (alternating which goes first), so that drift in
/// the machine's speed during the benchmark falls on both alike.
pub(super) fn run(exp: &ExpArgs, sample: &SampleArgs, against: &[String], kodp: &KodpChecks) -> u8 {
    let SampleArgs {
        scenes: n,
        ref split,
        from,
        each,
    } = *sample;
    let (plan, cfg, skeletons, rows) = match sampled_problems(exp, from, n, split) {
        Ok(v) => v,
        Err(code) => return code,
    };
    let base = match mpc_config(exp, &plan) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let mut arms = vec![Arm::new(
        if against.is_empty() {
            String::new()
        } else {
            "base".into()
        },
        base,
        kodp.clone(),
    )];
    if !against.is_empty() {
        let alt_exp = match against_exp(exp, against, "mpc", " (the arms share the LGP solutions)")
        {
            Ok(alt) => alt,
            Err(code) => return code,
        };
        let alt = match plan_of(&alt_exp).and_then(|plan| mpc_config(&alt_exp, &plan)) {
            Ok(c) => c,
            Err(code) => {
                eprintln!("  (in the --against configuration: {})", against.join(" "));
                return code;
            }
        };
        arms.push(Arm::new(against.join(" "), alt, kodp.clone()));
    }
    let mut lgp_ms = Vec::new();
    let (mut pairs, mut feasible) = (0usize, 0usize);
    let started = std::time::Instant::now();
    for scene in &rows {
        for sk in &skeletons {
            pairs += 1;
            let (p, sol, ms) = match solve_pair(scene, sk, &cfg) {
                Ok(v) => v,
                Err(code) => return code,
            };
            lgp_ms.push(ms);
            if sol.status != lgp::solver::Status::Feasible {
                continue;
            }
            feasible += 1;
            let row = lgp_stage::solution_row(scene, sk, &p, &sol, cfg.cost_scale);
            let n_arms = arms.len();
            for k in 0..n_arms {
                if let Err(e) = arms[(k + feasible) % n_arms].run(scene, sk, &row, &cfg, each) {
                    eprintln!("error: {e}");
                    return 2;
                }
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let base = &arms[0].cfg;
    println!(
        "mpc benchmark: {n} {split} scenes from {from} × {} skeletons, single thread, noise {} rad, {} rollout(s) per feasible pair:",
        skeletons.len(),
        base.noise_std,
        base.rollouts
    );
    println!(
        "  pairs {pairs}, feasible {feasible}; lgp solve: median {:.2} ms",
        pct(&mut lgp_ms, 0.5)
    );
    for arm in &mut arms {
        arm.summary();
    }
    let lgp_s = lgp_ms.iter().sum::<f64>() / 1e3;
    let (mpc_s, steps) = (arms[0].total_s(), arms[0].step_ms.len());
    println!(
        "  totals: lgp {lgp_s:.2} s, refine + cost-to-go + rollouts {mpc_s:.2} s{}",
        if arms.len() > 1 { " (base)" } else { "" }
    );
    let total = lgp_s + mpc_s;
    println!(
        "  lgp + mpc on one thread: {total:.1} s of {wall:.1} s wall, {:.2} scenes/s, {:.0} transitions/s",
        rows.len() as f64 / total,
        steps as f64 / total
    );
    0
}
