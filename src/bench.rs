//! `tampkit bench mpc` and `tampkit bench data`: the MPC's one-step solve and rollouts on one
//! thread, and data generation (scenes + lgp + mpc) end to end through the pipeline.

use pipeline::exec::RunOptions;
use pipeline::run::{self, RunRequest};
use pipeline::CancelFlag;

use crate::{print_record, project_version, sampled_problems, ExpArgs};

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

pub fn mpc(exp: &ExpArgs, from: u32, n: u32, split: &str, each: bool) -> u8 {
    let (plan, cfg, skeletons, rows) = match sampled_problems(exp, from, n, split) {
        Ok(v) => v,
        Err(code) => return code,
    };
    let Some(mc) = plan.stages.iter().find(|s| s.name() == "mpc").map(|s| s.config.clone()) else {
        eprintln!("error: {}: the experiment needs an [mpc] section for this benchmark", exp.experiment.display());
        return 2;
    };
    let mcfg = match mpc::stage::MpcStageConfig::from_config(&mc) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return 2;
        }
    };
    let (mut lgp_ms, mut prepare_ms, mut rollout_ms, mut step_ms) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut pairs, mut feasible, mut rollouts, mut completed) = (0usize, 0usize, 0usize, 0usize);
    let mut deviations = Vec::new();
    let started = std::time::Instant::now();
    for scene in &rows {
        for sk in &skeletons {
            pairs += 1;
            let p = match lgp::stage::problem(scene, sk, &cfg) {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("error: {e}");
                    return 2;
                }
            };
            let t0 = std::time::Instant::now();
            let sol = lgp::solver::solve(&p, &cfg.solver, lgp::stage::solve_seed(scene, sk.skeleton));
            lgp_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            if sol.status != lgp::solver::Status::Feasible {
                continue;
            }
            feasible += 1;
            let row = lgp::stage::solution_row(scene, sk, &p, &sol, cfg.cost_scale);
            let t0 = std::time::Instant::now();
            let pre = match mpc::stage::prepare(scene, sk, &row, &cfg, &mcfg) {
                Ok(Some(pre)) => pre,
                Ok(None) => {
                    eprintln!("  scene {} skeleton {}: the cost-to-go is not positive definite", scene.scene, sk.skeleton);
                    continue;
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    return 2;
                }
            };
            prepare_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            // What the noiseless rollout leaves the path for: the refined solution's
            // stationarity ‖∇L‖∞, and the largest one-step deviation from x*_t when started
            // at the nominal x*_{t−1} (no accumulation).
            let diagnosis = if each {
                let (gl, _) = lgp::solver::lagrangian_gradient(&pre.problem, &pre.solution.path, &pre.solution.multipliers);
                let grad_l = gl.iter().flat_map(|x| x.iter()).fold(0.0f64, |m, a| m.max(a.abs()));
                let path = &pre.solution.path;
                let (mut open_loop, mut worst_t) = (0.0f64, 0);
                for t in 1..=path.len() {
                    let tail = mpc::onestep::Tail::of(&pre.ctg, path, t);
                    let nominal = mpc::onestep::NominalStep::of(&pre.problem, path, t);
                    let r = mpc::onestep::one_step(&pre.problem, t, pre.problem.prev(path, t), &path[t - 1], &tail, &nominal, &mcfg.mpc);
                    let d = (r.x - path[t - 1]).rows(0, world::DOF).amax();
                    if d > open_loop {
                        (open_loop, worst_t) = (d, t);
                    }
                }
                format!(", |∇L| {grad_l:.1e}, tilt {:.1e}, open-loop step deviation {open_loop:.1e} rad (t {worst_t})", pre.ctg.tilt)
            } else {
                String::new()
            };
            for k in 0..mcfg.rollouts as u32 {
                let t0 = std::time::Instant::now();
                let r = mpc::onestep::rollout(&pre.problem, &pre.solution.path, &pre.ctg, mcfg.noise_std, mpc::stage::rollout_seed(scene, sk.skeleton, k), &mcfg.mpc);
                rollout_ms.push(t0.elapsed().as_secs_f64() * 1e3);
                step_ms.extend_from_slice(&r.step_ms);
                let s = mpc::stage::rollout_row(scene, sk.skeleton, k, mcfg.noise_std, &pre, &r);
                rollouts += 1;
                completed += usize::from(s.completed);
                deviations.push(s.max_deviation_rad);
                if each || !s.completed {
                    println!(
                        "  scene {:>4} sk {:>2} {:<40} rollout {k}: {} final touch {:.2} mm, eq {:.1e}, ineq {:.1e}, interior {:.1e}, deviation {:.2e} rad, cost {:.4} (nominal {:.4}){diagnosis}",
                        scene.scene,
                        sk.skeleton,
                        sk.actions.join(" "),
                        if s.completed { "completed" } else { "NOT COMPLETED" },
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
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let steps = step_ms.len();
    println!(
        "mpc benchmark: {n} {split} scenes from {from} × {} skeletons, single thread, noise {} rad, {} rollout(s) per feasible pair:",
        skeletons.len(),
        mcfg.noise_std,
        mcfg.rollouts
    );
    println!("  pairs {pairs}, feasible {feasible}, rollouts {rollouts}, completed {completed} ({:.1}%)", 100.0 * completed as f64 / rollouts.max(1) as f64);
    println!("  one-step solve: median {:.3} ms, p90 {:.3} ms, max {:.3} ms over {steps} steps", pct(&mut step_ms, 0.5), pct(&mut step_ms, 0.9), pct(&mut step_ms, 1.0));
    println!("  refine + cost-to-go per feasible pair: median {:.2} ms, p90 {:.2} ms", pct(&mut prepare_ms, 0.5), pct(&mut prepare_ms, 0.9));
    println!("  rollout: median {:.2} ms; lgp solve: median {:.2} ms", pct(&mut rollout_ms, 0.5), pct(&mut lgp_ms, 0.5));
    let within = deviations.iter().filter(|d| **d <= 1e-3).count();
    println!(
        "  largest deviation from the path per rollout: median {:.2e} rad, max {:.2e} rad; within 1e-3 rad: {within} of {}",
        pct(&mut deviations, 0.5),
        pct(&mut deviations, 1.0),
        deviations.len()
    );
    let sum = |v: &[f64]| v.iter().sum::<f64>() / 1e3;
    let total = sum(&lgp_ms) + sum(&prepare_ms) + sum(&rollout_ms);
    println!("  totals: lgp {:.2} s, refine + cost-to-go {:.2} s, rollouts {:.2} s", sum(&lgp_ms), sum(&prepare_ms), sum(&rollout_ms));
    println!(
        "  lgp + mpc on one thread: {total:.1} s of {wall:.1} s wall, {:.2} scenes/s, {:.0} transitions/s",
        rows.len() as f64 / total,
        steps as f64 / total
    );
    0
}

pub fn data(exp: ExpArgs, jobs: usize, keep: bool) -> u8 {
    let store = std::env::temp_dir().join(format!("tampkit-bench-data-{}", std::process::id()));
    let registry = catalog::registry();
    let req = RunRequest {
        experiment: exp.experiment.clone(),
        overrides: exp.overrides.clone(),
        store: store.clone(),
        options: RunOptions { jobs, force: Vec::new(), isolate: Vec::new(), worker_exe: None, project_version: project_version().to_string() },
        out: None,
    };
    let progress = pipeline::progress::for_stderr();
    let result = run::run(&registry, &req, progress.as_ref(), &CancelFlag::default());
    let code = match result {
        Ok(rec) => {
            print_record(&rec);
            let stage = |name: &str| rec.stages.iter().find(|s| s.stage == name);
            let wall: f64 = ["scenes", "skeletons", "lgp", "mpc"].iter().filter_map(|n| stage(n)).map(|s| s.wall_secs).sum();
            let scenes = stage("scenes").and_then(|s| s.rows.get("scenes")).copied().unwrap_or(0);
            let transitions = stage("mpc").and_then(|s| s.rows.get("transitions")).copied().unwrap_or(0);
            println!(
                "data generation with {jobs} jobs: {scenes} scenes, {transitions} transitions in {wall:.1} s (scenes {:.1} s, lgp {:.1} s, mpc {:.1} s): {:.2} scenes/s, {:.0} transitions/s",
                stage("scenes").map_or(0.0, |s| s.wall_secs),
                stage("lgp").map_or(0.0, |s| s.wall_secs),
                stage("mpc").map_or(0.0, |s| s.wall_secs),
                scenes as f64 / wall,
                transitions as f64 / wall
            );
            0
        }
        Err(e) => {
            eprintln!("error: {e}");
            e.exit_code() as u8
        }
    };
    if keep {
        println!("store kept at {}", store.display());
    } else {
        let _ = std::fs::remove_dir_all(&store);
    }
    code
}
