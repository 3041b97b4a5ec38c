//! Tests of the program and the solver on whole problems.

use crate::logic::{self, Geometric};
use crate::nlp::{self, NlpConfig, Problem};
use crate::solver::{self, SolverConfig};
use world::Scene;

/// The program of skeleton `index` (of the 10) in `scene`.
pub fn problem(scene: Scene, index: usize) -> Problem {
    let d = logic::domain();
    let sk = &logic::skeletons(&d, 3)[index];
    let g: Vec<Geometric> = sk.actions.iter().map(|a| d[*a].geometric).collect();
    Problem::new(scene, nlp::phases(&g).unwrap(), NlpConfig::default())
}

/// Prints the solver's progress on one problem: PROBE="gx gy sx sy yaw len skeleton".
#[test]
fn probe() {
    let Ok(spec) = std::env::var("PROBE") else { return };
    let v: Vec<f64> = spec.split_whitespace().map(|x| x.parse().unwrap()).collect();
    let sc = Scene::new([v[0], v[1]], [v[2], v[3]], v[4], v[5]);
    let p = problem(sc, v[6] as usize);
    let s = solver::solve(&p, &SolverConfig::default(), 1);
    println!("{:?} init {} cost {:.4} eq {:.2e} ineq {:.2e} it {}", s.status, s.init, s.cost, s.eq_violation, s.ineq_violation, s.iterations);
    let mut last = (u32::MAX, u32::MAX);
    for h in &s.history {
        if (h.init, h.outer) != last {
            println!();
            print!("init {} outer {} mu {:.0e}:", h.init, h.outer, h.mu);
            last = (h.init, h.outer);
        }
        print!(" [{:.3} {:.1e} {:.1e}]", h.cost, h.eq_violation, h.ineq_violation);
    }
    println!();
}
