//! Examples packed into contiguous buffers, the layout a training step hands to libtorch
//! (`Tensor::from_slice` and a view per field).

use crate::{BLOCK, DOF, Example};

/// A batch of examples and every transition of their trajectories, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// K of each example.
    pub lengths: Vec<i64>,
    /// Σ K: the actions' stable ids, example after example.
    pub action_ids: Vec<i64>,
    /// Σ K × CHANNELS × height × width.
    pub images: Vec<f32>,
    pub feasible: Vec<f32>,
    pub z_star: Vec<f32>,
    /// V₁* (+∞ for an infeasible example).
    pub v1_star: Vec<f32>,
    /// B × SCENE_GEOMETRY: each example's [`Example::geometry`].
    pub geometry: Vec<f32>,
    /// Per trajectory: its example's index in the batch and its number of steps.
    pub trajectory_example: Vec<i64>,
    pub trajectory_steps: Vec<i64>,
    /// Per trajectory: the rollout completed its skeleton (final touch within 2 cm, no row
    /// violated; [`crate::Trajectory::completed`]).
    pub trajectory_completed: Vec<bool>,
    /// Per transition (N = Σ steps), trajectory after trajectory.
    pub phase: Vec<i64>,
    /// N × 14.
    pub q_prev: Vec<f32>,
    /// N × 14.
    pub dq: Vec<f32>,
    pub v: Vec<f32>,
    pub control_weight: Vec<f32>,
    /// N × 196.
    pub hess_cost: Vec<f32>,
    /// N × 196.
    pub hess_h: Vec<f32>,
    pub flags: Vec<u8>,
}

impl Batch {
    /// Packs `examples`; every example must have the images of the same size.
    pub fn collate(examples: &[Example]) -> Batch {
        let mut b = Batch::default();
        let k: usize = examples.iter().map(|e| e.actions.len()).sum();
        let n: usize = examples.iter().map(Example::transitions).sum();
        let image = examples
            .first()
            .map_or(0, |e| e.images.first().map_or(0, |i| i.len()));
        b.images.reserve(k * image);
        b.q_prev.reserve(n * DOF);
        b.dq.reserve(n * DOF);
        b.hess_cost.reserve(n * BLOCK);
        b.hess_h.reserve(n * BLOCK);
        for (i, e) in examples.iter().enumerate() {
            b.lengths.push(e.actions.len() as i64);
            b.action_ids
                .extend(e.actions.iter().map(|a| i64::from(a.id())));
            for img in &e.images {
                b.images.extend_from_slice(img);
            }
            b.feasible.push(if e.feasible { 1.0 } else { 0.0 });
            b.z_star.push(e.z_star as f32);
            b.v1_star.push(e.v1_star as f32);
            b.geometry.extend(e.geometry.map(|g| g as f32));
            for t in &e.trajectories {
                b.trajectory_example.push(i as i64);
                b.trajectory_steps.push(t.steps() as i64);
                b.trajectory_completed.push(t.completed);
                b.phase.extend(t.phase.iter().map(|&p| i64::from(p)));
                b.q_prev.extend_from_slice(&t.q_prev);
                b.dq.extend_from_slice(&t.dq);
                b.v.extend_from_slice(&t.v);
                b.control_weight.extend_from_slice(&t.control_weight);
                b.hess_cost.extend_from_slice(&t.hess_cost);
                b.hess_h.extend_from_slice(&t.hess_h);
                b.flags.extend_from_slice(&t.flags);
            }
        }
        b
    }

    pub fn examples(&self) -> usize {
        self.lengths.len()
    }

    pub fn transitions(&self) -> usize {
        self.phase.len()
    }
}
