//! Tests of the program and the solver on whole problems.

use crate::logic::{self, Geometric};
use crate::nlp::{self, NlpConfig, Problem};
use crate::solver::{self, SolverConfig, Status};
use world::Scene;

/// The program of skeleton `index` (of the 10) in `scene`.
pub fn problem(scene: Scene, index: usize) -> Problem {
    let d = logic::domain();
    let sk = &logic::skeletons(&d, 3)[index];
    let g: Vec<Geometric> = sk.actions.iter().map(|a| d[*a].geometric).collect();
    Problem::new(scene, nlp::phases(&g).unwrap(), NlpConfig::default())
}

#[test]
fn probe() {
    let sc = Scene::new([-0.5, 0.4], [0.3, 0.3], 0.4, 0.5);
    for k in 0..10 {
        let p = problem(sc, k);
        let t0 = std::time::Instant::now();
        let s = solver::solve(&p, &SolverConfig::default(), 1);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        println!("sk {k}: {:?} init {} cost {:.4} eq {:.2e} ineq {:.2e} it {} {ms:.1} ms", s.status, s.init, s.cost, s.eq_violation, s.ineq_violation, s.iterations);
        for h in &s.history {
            println!("    {:?}", h);
        }
    }
    let _ = Status::Feasible;
}
