//! The training-step benchmark (`tampkit bench train`, run in `tampkit-worker`): the `full`
//! model at the design sizes on one batch of the design's shape, forward, backward and Adam,
//! timed per step, either as the train stage's defaults build it ([`Config::Defaults`]) or
//! as the paper's plain networks ([`Config::Paper`]). The batch's network inputs are also
//! written as safetensors, so that `scripts/bench_train.py` times PyTorch on exactly the same
//! tensors.

use std::path::Path;
use std::time::Instant;

use tch::{Device, Kind, Tensor};

use crate::model::{Inputs, LossConfig, Model, ModelConfig, Variant};

/// Which `full` model is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Config {
    /// The train stage's default settings: anchored ψ whose target the end-feature loss
    /// fits, with the target gain's rows; Ω's CNN with coordinate channels, and the skip term.
    Defaults,
    /// The paper's networks and loss: plain ψ, no coordinate channels, no target loss.
    Paper,
}

impl Config {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "defaults" => Some(Self::Defaults),
            "paper" => Some(Self::Paper),
            _ => None,
        }
    }

    /// The model and loss settings of this configuration at `image_size`.
    pub fn settings(self, image_size: usize) -> (ModelConfig, LossConfig) {
        match self {
            Self::Defaults => {
                let tc = train_stage::TrainConfig {
                    variant: "full".into(),
                    ..train_stage::TrainConfig::defaults()
                };
                let model = crate::train::model_config(&tc, image_size as i64)
                    .expect("the `full` variant exists");
                (model, crate::train::loss_config(&tc))
            }
            Self::Paper => {
                let mut model = ModelConfig::new(Variant::Full);
                model.image_size = image_size as i64;
                (model, LossConfig::default())
            }
        }
    }
}

/// The batch's shape (DESIGN.md §8: 32 trajectories of K = 3 phases of T = 20 steps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    pub trajectories: usize,
    pub k: usize,
    pub steps_per_phase: usize,
    pub image_size: usize,
}

impl Default for Shape {
    fn default() -> Self {
        Self {
            trajectories: 32,
            k: 3,
            steps_per_phase: 20,
            image_size: 64,
        }
    }
}

/// A batch of `shape` with one trajectory per skeleton (so that Ω runs on as many skeletons
/// as there are trajectories), drawn from a fixed sequence: configurations near q_home,
/// small Δq, positive definite H blocks, masks and depths in their ranges.
pub fn synthetic_batch(shape: Shape) -> dataset::Batch {
    use dataset::{BLOCK, CHANNELS, DOF};
    let mut x = 0.5f64;
    let mut rnd = move || {
        x = (x * 7919.0 + 0.1234567).fract();
        x as f32
    };
    let mut b = dataset::Batch::default();
    let t = shape.k * shape.steps_per_phase;
    let home = world::q_home();
    for e in 0..shape.trajectories {
        b.lengths.push(shape.k as i64);
        b.action_ids
            .extend((0..shape.k).map(|i| ((e + i) % 6) as i64));
        let side = shape.image_size * shape.image_size;
        for _ in 0..shape.k * CHANNELS * side {
            b.images.push(rnd());
        }
        b.feasible.push(1.0);
        b.z_star.push(0.5 + 0.4 * rnd());
        b.v1_star.push(1.0);
        b.geometry
            .extend((0..dataset::SCENE_GEOMETRY).map(|_| rnd() - 0.5));
        b.trajectory_example.push(e as i64);
        b.trajectory_steps.push(t as i64);
        b.trajectory_completed.push(true);
        for s in 0..t {
            b.phase.push((s / shape.steps_per_phase) as i64);
            b.q_prev
                .extend(home.iter().map(|q| *q as f32 + 0.3 * (rnd() - 0.5)));
            b.dq.extend((0..DOF).map(|_| 0.05 * (rnd() - 0.5)));
            b.v.push(rnd());
            b.control_weight.push(1.0);
            let g: Vec<f32> = (0..DOF).map(|_| rnd() - 0.5).collect();
            for r in 0..DOF {
                for c in 0..DOF {
                    b.hess_cost.push(if r == c { 2.0 + rnd() } else { 0.0 });
                    b.hess_h.push(g[r] * g[c]);
                }
            }
            b.flags.push(0);
        }
    }
    debug_assert_eq!(b.hess_cost.len(), shape.trajectories * t * BLOCK);
    b
}

/// Seconds per training step of the `full` model on `inputs` after `warmup` steps, one entry
/// per timed step.
pub fn time_steps(
    model: &Model,
    inputs: &Inputs,
    lc: &LossConfig,
    warmup: usize,
    steps: usize,
) -> Result<Vec<f64>, tch::TchError> {
    let mut opt = crate::adam::Adam::new(&model.vs, 1e-3);
    let mut out = Vec::with_capacity(steps);
    for i in 0..warmup + steps {
        let t0 = Instant::now();
        let l = model.losses(inputs, lc);
        opt.backward_step(&l.total);
        // Waits for the step (the CPU runs it synchronously; on CUDA this synchronises).
        let _ = l.total.double_value(&[]);
        if i >= warmup {
            out.push(t0.elapsed().as_secs_f64());
        }
    }
    Ok(out)
}

/// What one benchmark run measured.
#[derive(Debug, Clone)]
pub struct TrainBench {
    pub transitions: i64,
    /// Seconds to turn the collated batch into the network's tensors (φ, ∂φ/∂q, H scaling).
    pub prepare_s: f64,
    pub step_s: Vec<f64>,
}

/// Builds the model of `config` and the batch, writes the batch's tensors to `batch_out`
/// (safetensors, for the PyTorch script) when given, and times `steps` training steps on
/// `threads` threads.
pub fn run(
    shape: Shape,
    config: Config,
    threads: i32,
    warmup: usize,
    steps: usize,
    batch_out: Option<&Path>,
) -> Result<TrainBench, tch::TchError> {
    tch::set_num_threads(threads);
    tch::manual_seed(0);
    let (cfg, lc) = config.settings(shape.image_size);
    let model = Model::new(cfg, Device::Cpu);
    let batch = synthetic_batch(shape);
    let t0 = Instant::now();
    let x = Inputs::new(
        &batch,
        shape.image_size as i64,
        &lc,
        Device::Cpu,
        Kind::Float,
    );
    let prepare_s = t0.elapsed().as_secs_f64();
    if let Some(path) = batch_out {
        write_inputs(&x, path)?;
    }
    let step_s = time_steps(&model, &x, &lc, warmup, steps)?;
    Ok(TrainBench {
        transitions: x.transitions,
        prepare_s,
        step_s,
    })
}

/// The network's inputs as named tensors (the names `scripts/bench_train.py` reads).
fn write_inputs(x: &Inputs, path: &Path) -> Result<(), tch::TchError> {
    let lengths = Tensor::from_slice(&x.lengths);
    let traj_lengths = Tensor::from_slice(&x.traj_lengths);
    // The rows past the first `transitions` of the per-row tensors are the rest rows.
    let transitions = Tensor::from_slice(&[x.transitions]);
    let mut named: Vec<(&str, &Tensor)> = vec![
        ("transitions", &transitions),
        ("images", &x.images),
        ("action_ids", &x.action_ids),
        ("lengths", &lengths),
        ("z_star", &x.z_star),
        ("traj_lengths", &traj_lengths),
        ("c_index", &x.c_index),
        ("p", &x.p),
        ("trans_c", &x.trans_c),
        ("trans_v_bar", &x.trans_v_bar),
        ("phi_prev", &x.phi_prev),
        ("dphi_prev", &x.dphi_prev),
        ("phi_next", &x.phi_next),
        ("dq", &x.dq),
        ("v", &x.v),
        ("h", &x.h),
        ("weight", &x.weight),
        ("v_weight", &x.v_weight),
        ("end_target", &x.end_target),
    ];
    if let Some((g, shown)) = &x.geometry {
        named.push(("geometry", g));
        named.push(("geometry_shown", shown));
    }
    Tensor::write_safetensors(&named, path)
}
