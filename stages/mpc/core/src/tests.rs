//! KODP against re-optimisation of the tail with the LGP trajectory optimiser.

use lgp::nlp::{self, NlpConfig, Problem, State};
use lgp::solver::{self, Solution, SolverConfig, Status};
use world::Scene;

use crate::kodp::{KodpConfig, cost_to_go};

fn problem(scene: Scene, index: usize) -> Problem {
    Problem::of_skeleton(scene, index, NlpConfig::default())
}

/// Every feasible skeleton of two scenes: (skeleton, problem, refined solution, cost-to-go).
fn feasible_pairs() -> Vec<(usize, Problem, Solution, crate::kodp::CostToGo)> {
    let scenes = [
        Scene::new([-0.3, 0.45], [0.25, 0.3], 0.4, 0.45),
        Scene::new([0.35, 0.5], [-0.2, 0.25], -0.6, 0.5),
    ];
    let mut out = Vec::new();
    for sc in scenes {
        for k in 0..10 {
            let p = problem(sc, k);
            if let Some((s, v)) = polished_with_cost_to_go(&p) {
                out.push((k, p, s, v));
            }
        }
    }
    out
}

/// The problem's LGP solution, refined as the `mpc` stage refines it by default (projected
/// onto its constraints), with its cost-to-go; None if it is infeasible.
fn polished_with_cost_to_go(p: &Problem) -> Option<(Solution, crate::kodp::CostToGo)> {
    let s = solver::solve(p, &SolverConfig::default(), 1);
    if s.status != Status::Feasible {
        return None;
    }
    let s = crate::kodp::refine(
        p,
        &s,
        &SolverConfig::default(),
        &crate::kodp::RefineConfig::default(),
    );
    let v = cost_to_go(p, &s.path, &s.multipliers, &KodpConfig::default())
        .expect("the cost-to-go's blocks are positive definite");
    Some((s, v))
}

/// At the data's noise: for steps t drawn at random and perturbations of q_{t−1} drawn like
/// the MPC's (Gaussian, std 0.01 and 0.03 rad per joint; norms ≈ 0.037 and 0.11), the
/// quadratic model's change of the tail cost against the change found by re-optimising the
/// tail, on the stage's default refinement and KODP settings. A failed re-optimisation counts
/// as an infinite error: it is in the percentiles and in the failure count, not dropped.
/// Claimed: median relative error below 5 % and few failures at both noise levels, and at
/// std 0.01 at least 80 % of the checks within 15 %. Not claimed: the p90 (issue 13's target,
/// 15 % at std 0.01, is measured by `tampkit bench mpc --kodp N` on many more scenes): these
/// two scenes hold three pairs whose second phase the model misses, where the perturbation
/// moves the optimum onto or off a contact or limit that the model holds as an equality, and
/// at std 0.03 that happens to one check in six.
#[test]
fn kodp_predicts_the_reoptimised_tail_cost_at_the_data_noise() {
    use crate::kodp::check_tail_predictions;
    let solved = feasible_pairs();
    let pct = world::stats::percentile;
    for (std, checks) in [(0.01, 10), (0.03, 4)] {
        let mut errors = Vec::new();
        for (k, p, s, v) in &solved {
            let c = check_tail_predictions(
                p,
                s,
                v,
                &SolverConfig::default(),
                std,
                checks,
                11 + *k as u64,
            );
            errors.extend(c.iter().map(|c| c.relative_error()));
            for c in &c {
                if c.relative_error() > 0.15 {
                    println!(
                        "  std {std} skeleton {k} {c:?} steps {} err {:.2}",
                        s.path.len(),
                        c.relative_error()
                    );
                }
            }
        }

        let n = errors.len();
        let failed = errors.iter().filter(|e| e.is_infinite()).count();
        let (m, p90) = (pct(&mut errors, 0.5), pct(&mut errors, 0.9));
        println!(
            "noise std {std}: {n} perturbations, {failed} re-optimisations failed; relative error of the tail-cost change median {m:.3}, p90 {p90:.3}"
        );
        assert!(n >= 60, "only {n} comparisons");
        assert!(m < 0.05, "tail-cost change at std {std}: median {m}");
        let within = errors.iter().filter(|e| **e <= 0.15).count();
        assert!(
            std > 0.01 || within * 10 >= n * 8,
            "tail-cost change at std {std}: {within} of {n} checks within 15 %"
        );
        assert!(
            failed * 10 <= n,
            "{failed} of {n} re-optimisations failed at std {std}"
        );
    }
}

/// Rollouts of the one-step MPC around polished LGP solutions: without noise they reproduce
/// the LGP path; with std 0.03 rad on q every step they complete the skeleton.
/// A failed rollout prints the rows it violates per step.
#[test]
fn rollouts_reproduce_the_path_without_noise_and_complete_it_with_noise() {
    use crate::onestep::{MpcConfig, NominalStep, rollout};
    let solved = feasible_pairs();
    let (mut pairs, mut completed, mut worst_dev) = (0, 0, 0.0f64);
    let mut times = Vec::new();
    for (k, p, s, v) in &solved {
        let steps = NominalStep::all(p, &s.path, &s.multipliers);
        let clean = rollout(p, &s.path, v, &steps, 0.0, 1, &MpcConfig::default());
        let dev = clean
            .steps
            .iter()
            .zip(&s.path)
            .map(|((_, r), x)| (r.x - x).rows(0, world::DOF).amax())
            .fold(0.0, f64::max);
        worst_dev = worst_dev.max(dev);
        if dev > 1e-3 {
            let rolled: Vec<State> = clean.steps.iter().map(|(_, r)| r.x).collect();
            println!(
                "  skeleton {k}: LGP cost {:.6}, noiseless rollout cost {:.6}",
                p.path_cost(&s.path),
                p.path_cost(&rolled)
            );
            for (t, ((_, r), x)) in clean.steps.iter().zip(&s.path).enumerate() {
                let d = r.x - x;
                if d.amax() > 1e-4 {
                    println!(
                        "    t {} deviation {:.1e} (joint {}), sqp {}, eq {:.1e}, ineq {:.1e}, interior {:.1e}",
                        t + 1,
                        d.amax(),
                        d.iamax(),
                        r.sqp_iterations,
                        r.eq_violation,
                        r.ineq_violation,
                        r.interior_violation
                    );
                }
            }
        }
        assert!(
            dev < 1e-3,
            "skeleton {k}: the noiseless rollout leaves the LGP path by {dev} rad"
        );
        pairs += 1;
        let t0 = std::time::Instant::now();
        let noisy = rollout(
            p,
            &s.path,
            v,
            &steps,
            0.03,
            7 + *k as u64,
            &MpcConfig::default(),
        );
        times.push(t0.elapsed().as_secs_f64() * 1e3 / noisy.steps.len() as f64);
        let ok = noisy.final_touch_m <= 0.02 && noisy.max_violation <= 1e-3;
        completed += usize::from(ok);
        if !ok {
            let mut c = nlp::StepConstraints::default();
            for (t, (xp, r)) in noisy.steps.iter().enumerate() {
                if r.eq_violation.max(r.ineq_violation) > 1e-4 {
                    p.constraints(t + 1, xp, &r.x, None, &mut c);
                    let rows: Vec<String> =
                        c.eq.iter()
                            .filter(|w| w.value.abs() > 1e-4)
                            .map(|w| format!("eq{}={:.1e}", w.id, w.value))
                            .chain(
                                c.ineq
                                    .iter()
                                    .filter(|w| w.value > 1e-4)
                                    .map(|w| format!("in{}={:.1e}", w.id, w.value)),
                            )
                            .collect();
                    println!(
                        "    t {} sqp {} qp {} interior {:.1e}: {}",
                        t + 1,
                        r.sqp_iterations,
                        r.qp_solved,
                        r.interior_violation,
                        rows.join(" ")
                    );
                }
            }
        }
        println!(
            "skeleton {k}: noiseless deviation {dev:.1e} rad; noisy: final touch {:.4} m, largest violation {:.1e}, {}",
            noisy.final_touch_m,
            noisy.max_violation,
            if ok { "completed" } else { "FAILED" }
        );
    }

    println!(
        "{completed}/{pairs} noisy rollouts completed; noiseless deviation ≤ {worst_dev:.1e} rad; median time per step {:.3} ms",
        world::stats::percentile(&mut times, 0.5)
    );
    assert!(pairs >= 6);
    assert!(
        completed * 100 >= 95 * pairs,
        "{completed}/{pairs} completed"
    );
}

/// The refinement's projection meets the equalities to 1e-6 (the LGP: 1e-3) on the feasible
/// skeletons of a scene, checked by the path checker (every pair, no cull) rather than the
/// projection's own bookkeeping, and never leaves a row worse than the LGP left it. Known gap:
/// on some paths every damped Gauss–Newton step is rejected (it would lower the held rows'
/// squares only by trading one kind of row for the other) and the rows stay at the LGP's
/// level: skeletons 2, 3 and 5 of this scene since joint 6 stops at 3.0 (2.2e-4 to 5.7e-4);
/// the one-step problem's nominal slack covers them.
#[test]
fn refinement_projects_the_path_onto_its_constraints() {
    let scene = Scene::new([0.35, 0.5], [-0.2, 0.25], -0.6, 0.5);
    let (mut checked, mut met) = (0, 0);
    for k in 0..10 {
        let p = problem(scene, k);
        let s = solver::solve(&p, &SolverConfig::default(), 1);
        if s.status != Status::Feasible {
            continue;
        }
        let r = crate::kodp::refine(
            &p,
            &s,
            &SolverConfig::default(),
            &crate::kodp::RefineConfig::default(),
        );
        let (before, after) = (p.check_path(&s.path, 1), p.check_path(&r.path, 1));
        println!(
            "skeleton {k}: eq {:.1e} → {:.1e}, ineq {:.1e} → {:.1e}, cost {:.6} → {:.6}",
            before.eq_violation,
            after.eq_violation,
            before.ineq_violation,
            after.ineq_violation,
            s.cost,
            r.cost
        );
        assert_eq!(r.status, Status::Feasible);
        assert!(
            after.eq_violation <= before.eq_violation,
            "skeleton {k}: equalities {} → {}",
            before.eq_violation,
            after.eq_violation
        );
        assert!(
            after.ineq_violation <= before.ineq_violation.max(1e-8),
            "skeleton {k}: inequalities {} → {}",
            before.ineq_violation,
            after.ineq_violation
        );
        checked += 1;
        met += usize::from(after.eq_violation <= 1e-6);
    }
    println!("{met} of {checked} projected paths meet their equalities to 1e-6");
    assert!(checked >= 5, "only {checked} feasible skeletons");
    assert!(
        met + 3 >= checked,
        "only {met} of {checked} projected paths meet their equalities to 1e-6"
    );
}

/// The active rows a step reports (the last QP's duals, the rows' gradients at x_t**) make
/// x_t** a KKT point of the one-step problem: ∇_{x_t}(f_t + V_{t+1}) + Σ_r dual_r ∇h_r = 0,
/// recomputed here from the problem and the cost-to-go, on rollouts at the data's noise
/// (std 0.03 rad) with the stage's default settings. Every step whose last QP step was taken
/// whole is checked; the steps the merit cut short (their x_t** is not the QP's answer) are
/// counted and must be rare.
#[test]
fn the_reported_active_rows_make_each_step_a_kkt_point() {
    use crate::onestep::{MpcConfig, NominalStep, Tail, rollout};
    let solved = feasible_pairs();
    let cfg = MpcConfig::default();
    let (mut checked, mut cut_short, mut worst) = (0, 0, 0.0f64);
    let mut residuals = Vec::new();
    for (k, p, s, v) in &solved {
        let steps = NominalStep::all(p, &s.path, &s.multipliers);
        let r = rollout(p, &s.path, v, &steps, 0.03, 11 + *k as u64, &cfg);
        for (i, (xp, step)) in r.steps.iter().enumerate() {
            let t = i + 1;
            assert!(step.qp_solved, "skeleton {k} step {t}: the QP failed");
            if !step.full_step {
                cut_short += 1;
                continue;
            }
            let tail = Tail::of(v, &s.path, t);
            let f = p.step_cost(t, xp, &step.x);
            let objective: State =
                f.grad_cur() + tail.gradient + tail.hessian * (step.x - tail.x_star);
            let mut g = objective;
            for a in &step.active {
                g += a.grad * a.dual;
            }
            // Relative to the objective's gradient; 1e-5 absolute (the SQP stops at steps
            // below 1e-6, times the Hessian's scale).
            let rel = g.amax() / objective.amax().max(1e-2);
            assert!(
                rel <= 1e-3,
                "skeleton {k} step {t}: stationarity residual {:.1e} (objective gradient {:.1e}; rows {:?})",
                g.amax(),
                objective.amax(),
                step.active
                    .iter()
                    .map(|a| (a.id.label(), a.dual))
                    .collect::<Vec<_>>()
            );
            worst = worst.max(rel);
            residuals.push(rel);
            checked += 1;
        }
    }

    println!(
        "{checked} steps checked: relative residual median {:.1e}, worst {worst:.1e}; {cut_short} steps cut short by the merit",
        world::stats::percentile(&mut residuals, 0.5)
    );
    assert!(checked >= 500, "{checked} steps");
    assert!(
        cut_short * 100 <= checked,
        "{cut_short} of {} steps cut short",
        checked + cut_short
    );
}
