//! Tests of the program and the solver on whole problems.

use crate::nlp::{self, NlpConfig};
use world::Scene;

pub use crate::nlp::Problem;

/// The program of skeleton `index` (of the 10) in `scene`, with the default config.
pub fn problem(scene: Scene, index: usize) -> Problem {
    Problem::of_skeleton(scene, index, NlpConfig::default())
}

/// A path near home with every joint and s moved, deterministic.
pub fn wiggled_path(p: &Problem, amplitude: f64) -> Vec<nlp::State> {
    (1..=p.steps())
        .map(|t| {
            let mut x = p.x0;
            for j in 0..nlp::NX {
                x[j] += amplitude * ((t * 31 + j * 7) as f64 * 0.37).sin();
            }
            x[nlp::S] = 0.05 * ((t as f64) * 0.3).cos();
            x
        })
        .collect()
}

/// Every constraint row of every step of every skeleton: its gradient with respect to
/// (x_{t−1}, x_t) against central differences, rows matched by id. Rows at a kink (the two
/// one-sided slopes disagree: a closest point switching features) are skipped and counted.
#[test]
fn every_constraint_row_gradient_matches_central_differences() {
    let scene = Scene::new([0.1, 0.45], [-0.05, 0.25], 0.6, 0.5);
    let (mut checked, mut kinks) = (0usize, 0usize);
    let mut worst: f64 = 0.0;
    for k in 0..10 {
        let mut p = problem(scene, k);
        p.cfg.cull_m = 0.5; // many collision rows
        p.cfg.steps_per_phase = 4;
        let path = wiggled_path(&p, 0.25);
        let eps = 1e-6;
        let mut sc = nlp::StepConstraints::default();
        let mut sp = nlp::StepConstraints::default();
        let mut sm = nlp::StepConstraints::default();
        for t in 1..=path.len() {
            let (xp, x) = (*p.prev(&path, t), path[t - 1]);
            p.constraints(t, &xp, &x, None, &mut sc);
            let rows: Vec<&nlp::Row> = sc.eq.iter().chain(sc.ineq.iter()).collect();
            for v in 0..2 * nlp::NX {
                if t == 1 && v < nlp::NX {
                    continue; // x_0 is fixed
                }
                let (mut xpp, mut xpm, mut xcp, mut xcm) = (xp, xp, x, x);
                if v < nlp::NX {
                    xpp[v] += eps;
                    xpm[v] -= eps;
                } else {
                    xcp[v - nlp::NX] += eps;
                    xcm[v - nlp::NX] -= eps;
                }
                p.constraints(t, &xpp, &xcp, None, &mut sp);
                p.constraints(t, &xpm, &xcm, None, &mut sm);
                let find = |s: &nlp::StepConstraints, eq: bool, id: crate::rows::RowId| {
                    if eq {
                        s.eq.iter().find(|r| r.id == id)
                    } else {
                        s.ineq.iter().find(|r| r.id == id)
                    }
                    .map(|r| r.value)
                };
                for (ri, row) in rows.iter().enumerate() {
                    let eq = ri < sc.eq.len();
                    let (Some(a), Some(b)) = (find(&sp, eq, row.id), find(&sm, eq, row.id)) else {
                        continue;
                    };
                    let (fwd, bwd) = ((a - row.value) / eps, (row.value - b) / eps);
                    if (fwd - bwd).abs() > 1e-3 {
                        kinks += 1;
                        continue;
                    }
                    let fd = (a - b) / (2.0 * eps);
                    let an = row.grad[v];
                    if v < nlp::NX && !row.prev {
                        assert!(
                            fd.abs() < 1e-6,
                            "skeleton {k} step {t} row {}: prev=false but ∂/∂x_(t−1)[{v}] = {fd:e}",
                            row.id
                        );
                    }
                    let err = (fd - an).abs();
                    worst = worst.max(err);
                    assert!(
                        err < 1e-5,
                        "skeleton {k} step {t} row {} (eq {eq}) var {v}: analytic {an:e}, central {fd:e}",
                        row.id
                    );
                    checked += 1;
                }
            }
        }
    }
    println!(
        "checked {checked} row × variable entries (largest error {worst:e}), skipped {kinks} at kinks"
    );
    assert!(checked > 20_000, "only {checked} entries checked");
    assert!(kinks * 100 < checked, "{kinks} kinks of {checked}");
}

/// The step cost's gradient and Hessian against central differences of its value and of its
/// gradient, at a rest step (phase end) and an ordinary one, with every joint and s moved.
#[test]
fn the_step_cost_derivatives_match_central_differences() {
    let scene = Scene::new([0.1, 0.45], [-0.05, 0.25], 0.6, 0.5);
    let mut p = problem(scene, 4);
    p.cfg.steps_per_phase = 3;
    let path = wiggled_path(&p, 0.2);
    let eps = 1e-6;
    let mut worst: f64 = 0.0;
    for t in [2, 3] {
        let (xp, x) = (*p.prev(&path, t), path[t - 1]);
        let f = p.step_cost(t, &xp, &x);
        let h = f.hessian();
        for v in 0..2 * nlp::NX {
            let moved = |d: f64| {
                let (mut a, mut b) = (xp, x);
                if v < nlp::NX {
                    a[v] += d
                } else {
                    b[v - nlp::NX] += d
                }
                p.step_cost(t, &a, &b)
            };
            let (fp, fm) = (moved(eps), moved(-eps));
            worst = worst.max(((fp.value - fm.value) / (2.0 * eps) - f.grad[v]).abs());
            for u in 0..2 * nlp::NX {
                worst = worst.max(((fp.grad[u] - fm.grad[u]) / (2.0 * eps) - h[(u, v)]).abs());
            }
        }
        assert_eq!(f.value, p.cost(t, &xp, &x));
        assert!(f.grad.norm() > 0.0 && h.norm() > 0.0);
    }
    assert!(worst < 1e-6, "largest derivative error {worst:e}");
}
