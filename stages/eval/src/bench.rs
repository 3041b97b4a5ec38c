//! The executor's benchmark (`tampkit bench sim`, run in `tampkit-worker`): policy steps per
//! second — the networks (π and E of every episode, batched) and the physics (one rapier world
//! per episode) — of a model of the design sizes with random parameters, on episodes whose
//! phases all run to a fixed length (no convergence, no disturbance) so that every repetition
//! does the same work.

use std::time::Instant;

use learn::model::{Model, ModelConfig, Variant};
use learn::predict::Predictor;
use schemas::skeletons::ActionId;
use sim::physics::{SimConfig, SimWorld};
use sim::replay::Criteria;
use tch::{Device, Kind, Tensor};

use crate::{Candidate, EpisodeSpec, ExecConfig};

/// One measurement.
#[derive(Debug, Clone)]
pub struct SimBench {
    pub episodes: usize,
    /// Control steps over all episodes of one repetition.
    pub steps: u64,
    /// Wall time of each repetition of the whole executor (s).
    pub execute_s: Vec<f64>,
    /// Of the networks alone on the same batches: π and E of every episode, `steps / episodes`
    /// times (s).
    pub network_s: Vec<f64>,
    /// Of the physics alone: every episode's world stepped as often (s).
    pub physics_s: Vec<f64>,
}

/// The skeletons the episodes cycle through: K = 1, 2 (a grasp) and 3 (a handover).
fn skeletons() -> [Vec<ActionId>; 3] {
    [
        vec![ActionId::TouchL],
        vec![ActionId::GraspR, ActionId::TouchStickEnd1],
        vec![ActionId::GraspL, ActionId::GraspR, ActionId::TouchStickEnd2],
    ]
}

/// Ω's plans for `skeletons` on random action-object images (3 × 64 × 64 each), in one batch:
/// what a model needs to run episodes without a scene's images (benchmarks, tests).
pub fn random_plans(
    pred: &Predictor,
    skeletons: &[Vec<ActionId>],
) -> Vec<learn::predict::SkeletonPlan> {
    let ids: Vec<Vec<i64>> = skeletons
        .iter()
        .map(|s| s.iter().map(|a| i64::from(a.id())).collect())
        .collect();
    let k: i64 = ids.iter().map(|a| a.len() as i64).sum();
    let images = Tensor::rand([k, 3, 64, 64], (Kind::Float, Device::Cpu));
    pred.plan(&images, &ids)
}

/// Times `episodes` episodes of `phase_steps` steps per phase, `repeats` times, on `threads`
/// libtorch threads.
pub fn run(threads: i32, episodes: usize, phase_steps: usize, repeats: usize) -> SimBench {
    tch::set_num_threads(threads);
    tch::manual_seed(0);
    let pred = Predictor {
        model: Model::new(ModelConfig::new(Variant::Full), Device::Cpu),
        r: 2.0,
    };
    let sk = skeletons();
    let plans = random_plans(&pred, &sk);
    let mut rng = world::rng::SplitMix64::new(7);
    let scenes: Vec<world::Scene> = (0..episodes)
        .map(|_| {
            let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
            world::Scene::new(
                [u(-0.6, 0.6), u(0.2, 0.6)],
                [u(-0.4, 0.4), u(0.2, 0.5)],
                u(-3.1, 3.1),
                u(0.3, 0.6),
            )
        })
        .collect();
    let specs: Vec<EpisodeSpec<'_>> = scenes
        .iter()
        .enumerate()
        .map(|(i, s)| EpisodeSpec {
            scene: *s,
            candidates: vec![Candidate {
                skeleton: (i % 3) as u32,
                actions: sk[i % 3].clone(),
                plan: &plans[i % 3],
            }],
            seed: i as u64,
            rec: None,
        })
        .collect();
    let cfg = ExecConfig {
        phase_steps,
        converged_dq_rad: 0.0,
        noise_std: 0.0,
        ..ExecConfig::default()
    };
    // Grasps always close and no touch succeeds: every phase runs its steps.
    let crit = Criteria {
        grasp_reach_m: 10.0,
        goal_m: 0.0,
        slip_m: 100.0,
        finger_opening_m: 100.0,
    };
    let sim_cfg = SimConfig::default();
    let steps: u64 = specs
        .iter()
        .map(|s| (s.candidates[0].actions.len() * phase_steps) as u64)
        .sum();
    let per_episode = (steps as usize).div_ceil(episodes);
    let q0 = world::q_home();
    let c = Tensor::stack(
        &specs
            .iter()
            .map(|s| pred.adapt(s.candidates[0].plan, &[q0]))
            .collect::<Vec<_>>(),
        0,
    );
    let qs = vec![q0; episodes];
    let (mut execute_s, mut network_s, mut physics_s) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..repeats {
        let t = Instant::now();
        let out = crate::execute(&pred, &specs, &cfg, sim_cfg, &crit);
        execute_s.push(t.elapsed().as_secs_f64());
        let ran: u64 = out.iter().map(|r| r.outcome.steps as u64).sum();
        assert_eq!(ran, steps, "every phase ran its {phase_steps} steps");
        let t = Instant::now();
        for _ in 0..per_episode {
            let _ = pred.step(&qs, &c);
        }
        network_s.push(t.elapsed().as_secs_f64());
        let mut worlds: Vec<SimWorld> = scenes
            .iter()
            .map(|s| SimWorld::new(s, &q0, sim_cfg))
            .collect();
        let t = Instant::now();
        for n in 0..per_episode {
            for w in &mut worlds {
                let mut q = *w.q();
                q[n % world::DOF] += 1e-3;
                w.step(&q);
            }
        }
        physics_s.push(t.elapsed().as_secs_f64());
    }
    SimBench {
        episodes,
        steps,
        execute_s,
        network_s,
        physics_s,
    }
}
