//! Inference for the evaluation (DESIGN.md §9): Ω once on a scene's images for every
//! skeleton, then per step π(q, c_k) and E_{c_k}(q) batched over many episodes at once, and
//! C at each switch. No gradients are kept.

use std::path::Path;

use tch::{Device, Tensor};

use crate::energy::{AtLimit, energy, features, policy, policy_within};
use crate::model::{Model, ModelConfig};
use crate::to_f64;

/// How near a joint must be to a limit to count as at it ([`Predictor::step_within`]), rad:
/// the executor clamps a joint onto its limit exactly.
pub const AT_LIMIT_RAD: f64 = 1e-9;

/// Ω's outputs for one skeleton: ĉ_{1:K} (K × n_c), z and v̄_{1:K}.
#[derive(Debug)]
pub struct SkeletonPlan {
    pub c_hat: Tensor,
    pub z: f64,
    pub v_bar: Vec<f64>,
    /// The skeleton's scene points (8) for ψ's target, with `EnergyConfig::points`.
    pub points: Option<Tensor>,
    /// The skeleton's action ids, phase by phase.
    pub actions: Vec<i64>,
}

/// [`Predictor::target_weights`]: one hand's weights over the scene's points and the points.
#[derive(Debug, Clone)]
pub struct TargetWeights {
    /// β of `EnergyConfig::affine` (the hand's own TCP weighs 1 − Σβ), else α.
    pub affine: bool,
    /// `energy::SCENE_POINTS` weights.
    pub weights: Vec<f64>,
    /// `energy::SCENE_POINTS` table-plane points (m).
    pub points: Vec<[f64; 2]>,
}

/// A trained model ready for inference.
pub struct Predictor {
    pub model: Model,
    /// R = r·I of the policy (the training run's `r`).
    pub r: f64,
}

impl Predictor {
    /// A model of `cfg` with the parameters of a checkpoint the train stage wrote.
    pub fn load(
        cfg: ModelConfig,
        checkpoint: &Path,
        r: f64,
        device: Device,
    ) -> Result<Self, tch::TchError> {
        let mut model = Model::new(cfg, device);
        model.load(checkpoint)?;
        Ok(Self { model, r })
    }

    /// Ω on several skeletons of one scene in one batch: `images` (ΣK × channels × H × W,
    /// skeleton after skeleton) and each skeleton's action ids.
    pub fn plan(&self, images: &Tensor, actions: &[Vec<i64>]) -> Vec<SkeletonPlan> {
        let device = self.model.vs.device();
        let lengths: Vec<i64> = actions.iter().map(|a| a.len() as i64).collect();
        let ids: Vec<i64> = actions.iter().flatten().copied().collect();
        let om = tch::no_grad(|| {
            self.model.reason_batch(
                &images.to_device(device),
                &Tensor::from_slice(&ids).to_device(device),
                &lengths,
            )
        });
        let z = to_f64(&om.z);
        let v_bar = to_f64(&om.v_bar);
        let mut at = 0i64;
        lengths
            .iter()
            .zip(z)
            .zip(actions)
            .map(|((&k, z), actions)| {
                let plan = SkeletonPlan {
                    c_hat: om.c_hat.narrow(0, at, k),
                    z,
                    v_bar: v_bar[at as usize..(at + k) as usize].to_vec(),
                    points: om.points.as_ref().map(|p| p.get(at)),
                    actions: actions.clone(),
                };
                at += k;
                plan
            })
            .collect()
    }

    /// c_k of one episode at its switch into phase k (0-based): C over ĉ_{1:k+1} and the
    /// observations p_{1:k+1} = φ(q) at the switches so far (one row of `qs` per switch), and
    /// the skeleton's actions.
    pub fn adapt(&self, plan: &SkeletonPlan, qs: &[[f64; world::DOF]]) -> Tensor {
        let k = qs.len() as i64;
        let kind = plan.c_hat.kind();
        let (p, _) = features(qs, kind);
        tch::no_grad(|| {
            self.model.adapt(
                &plan.c_hat.narrow(0, 0, k),
                &p.to_device(plan.c_hat.device()),
                plan.points.as_ref(),
                &plan.actions,
            )
        })
    }

    /// The TCP of `arm` in the target φ*(c) of an anchored ψ for one episode's `c` (n_c) at
    /// its configuration `q` (on which a handover's grasp depends with
    /// `EnergyConfig::rigid_follow`); None for a plain ψ.
    pub fn target_tcp(
        &self,
        q: &[f64; world::DOF],
        c: &Tensor,
        arm: world::Arm,
    ) -> Option<[f64; 3]> {
        self.target_hand(q, c, arm).map(|h| [h[0], h[1], h[2]])
    }

    /// The three points of `arm` in the target φ*(c) (TCP, back along the approach axis,
    /// along the finger axis; world::features), as [`Predictor::target_tcp`].
    pub fn target_hand(
        &self,
        q: &[f64; world::DOF],
        c: &Tensor,
        arm: world::Arm,
    ) -> Option<[f64; 9]> {
        let (phi, _) = features(std::slice::from_ref(q), c.kind());
        let phi = phi.to_device(c.device());
        let t = tch::no_grad(|| self.model.energy().target_at(&phi, &c.unsqueeze(0)))?;
        let t = to_f64(&t.flatten(0, -1));
        let o = 9 * arm as usize;
        Some(std::array::from_fn(|i| t[o + i]))
    }

    /// How φ*'s hand of `arm` is placed in the plane, for one episode's `c` (n_c): the
    /// weights of the scene's points in its translation (α, or β with an affine target) and
    /// the points themselves as c holds them (x, y: the goal, the stick's centre, end 1,
    /// end 2 as Ω read them, the left and right TCPs at the switch); None without
    /// `EnergyConfig::points`.
    pub fn target_weights(&self, c: &Tensor, arm: world::Arm) -> Option<TargetWeights> {
        let e = self.model.energy();
        let c = c.unsqueeze(0);
        let (w, p) = tch::no_grad(|| (e.point_weights(&c), e.scene_points(&c)));
        let (w, p) = (to_f64(&w?.get(0).get(arm as i64)), to_f64(&p?));
        Some(TargetWeights {
            affine: e.config().affine,
            weights: w,
            points: p.chunks(2).map(|xy| [xy[0], xy[1]]).collect(),
        })
    }

    /// Δq = π(q_i, c_i) and E_{c_i}(q_i) for a batch of episodes: `qs[i]` with parameters row
    /// i of `c` (B × `EnergyConfig::c_width`, rows of [`Predictor::adapt`]).
    pub fn step(&self, qs: &[[f64; world::DOF]], c: &Tensor) -> (Vec<[f64; world::DOF]>, Vec<f64>) {
        self.step_within(qs, c, None)
    }

    /// [`Predictor::step`] with the joint limits (lo, hi) where given: a joint at a limit (to
    /// [`AT_LIMIT_RAD`]) is not moved beyond it, and the other joints' step is the best
    /// without it ([`policy_within`]), where the executor would clamp the joint and keep the
    /// rest of eq. 4's step.
    pub fn step_within(
        &self,
        qs: &[[f64; world::DOF]],
        c: &Tensor,
        limits: Option<&([f64; world::DOF], [f64; world::DOF])>,
    ) -> (Vec<[f64; world::DOF]>, Vec<f64>) {
        let (phi, dphi) = features(qs, c.kind());
        let (phi, dphi) = (phi.to_device(c.device()), dphi.to_device(c.device()));
        let (dq, e) = tch::no_grad(|| {
            let (psi, j) = self.model.energy().forward_with_jacobian(&phi, c, &dphi);
            let dq = match limits {
                Some((lo, hi)) => {
                    let at_limit: Vec<Vec<AtLimit>> = qs
                        .iter()
                        .map(|q| {
                            (0..world::DOF)
                                .map(|k| {
                                    if q[k] >= hi[k] - AT_LIMIT_RAD {
                                        1
                                    } else if q[k] <= lo[k] + AT_LIMIT_RAD {
                                        -1
                                    } else {
                                        0
                                    }
                                })
                                .collect()
                        })
                        .collect();
                    policy_within(&psi, &j, self.r, &at_limit)
                }
                None => policy(&psi, &j, self.r),
            };
            (dq, energy(&psi))
        });
        let flat = to_f64(&dq.flatten(0, -1));
        let dq = flat
            .chunks(world::DOF)
            .map(|row| std::array::from_fn(|j| row[j]))
            .collect();
        (dq, to_f64(&e))
    }
}
