//! φ*'s heads set by least squares before the first epoch (`train.target_lsq`).
//!
//! φ*'s linear heads start at zero or at random, and Adam moves each weight by about the
//! learning rate per step: an affine target's weights must travel from 0 (the hand stays
//! where it is) to a sum of one over the stick's points before a grasp's target lies on the
//! stick, and fifteen epochs of steps do not take them there. The heads' constant part per
//! phase symbol (the columns of the phase's one-hot, `EnergyConfig::action` and `holder`, or
//! the bias without it) is the part a least-squares fit can set before training: with the
//! c-dependent weights at zero, φ* is a constant per symbol and, with `EnergyConfig::affine`,
//! each hand's TCP the affine combination of the scene's points that fits the training
//! phases' ends best ([`TargetFit::across`] for first grasps). Training then learns what
//! varies with c from there, or, with `train.target_hold`, only the base head does.

use std::collections::BTreeMap;

use tch::{Kind, Tensor};

use crate::energy::{ACTIONS, Energy, SCENE_POINTS};
use schemas::skeletons::ActionId;

/// The affine weights' ridge as a distance (m): a weight is worth its size only where it moves
/// the target by more than this per unit.
pub const RIDGE_M: f64 = 0.01;

/// The sums of the target loss's normal equations per group (the phase's symbol with
/// `EnergyConfig::action`, `crate::model::phase_symbol`; one group without), accumulated by
/// [`Energy::accumulate_target_fit`].
#[derive(Debug, Default)]
pub struct TargetFit {
    per_group: BTreeMap<i64, GroupSums>,
    /// A first grasp's grasping hand counts its residual across Ω's stick fully and along it
    /// at [`ALONG_WEIGHT`] (`train.target_lsq_across`; needs the holder's symbols).
    across: bool,
}

/// The weight of a first grasp's residual along Ω's stick with [`TargetFit::across`]. Where
/// along the stick the planner grasps varies from scene to scene, and a constant weight per
/// symbol cannot follow it; counted fully, the least-squares trade of that error for the error
/// across the stick puts the target a fifth of the way back towards the hand (weights summing
/// to 0.8 over the stick with the scenes' true points, issue 15's notes). A grasp closes
/// anywhere along the stick; this small weight only chooses where.
pub const ALONG_WEIGHT: f64 = 0.01;

#[derive(Debug)]
struct GroupSums {
    /// Σw.
    weight: f64,
    /// Σw·φ_end (n_φ).
    target: Tensor,
    /// Per hand Σw·DᵀD (2 × P × P), D = [P_j − P_own]_j (2 × P) the scene's points from
    /// the hand's own TCP at the switch (the affine target).
    ata: Option<Tensor>,
    /// Per hand Σw·Dᵀ(x_end − P_own) (2 × P), x_end the hand's TCP in the plane at the end.
    atb: Option<Tensor>,
}

impl TargetFit {
    /// An empty fit; `across` as [`TargetFit::across`].
    pub fn new(across: bool) -> Self {
        Self {
            per_group: BTreeMap::new(),
            across,
        }
    }
}

impl Energy {
    /// Adds phase ends to `fit`: `c` (rows × `EnergyConfig::c_width`) the phases'
    /// parameters, `want` (rows × n_φ) φ where each ended (the target loss's target), `w`
    /// (rows) its weight in the loss, `actions` (rows, i64) each phase's symbol (its action
    /// id without `EnergyConfig::holder`). Does nothing for a ψ without a target.
    pub fn accumulate_target_fit(
        &self,
        fit: &mut TargetFit,
        c: &Tensor,
        want: &Tensor,
        w: &Tensor,
        actions: &Tensor,
    ) {
        if self.target.is_none() || c.size()[0] == 0 {
            return;
        }
        let opts = (Kind::Double, tch::Device::Cpu);
        let c = c.to_kind(Kind::Double).to_device(tch::Device::Cpu);
        let want = want.to_kind(Kind::Double).to_device(tch::Device::Cpu);
        let w = w.to_kind(Kind::Double).to_device(tch::Device::Cpu);
        let ids = Vec::<i64>::try_from(actions.to_device(tch::Device::Cpu))
            .expect("action ids are a 1-D i64 tensor");
        let group = |a: i64| if self.cfg.action { a } else { -1 };
        let mut keys: Vec<i64> = ids.iter().map(|&a| group(a)).collect();
        keys.sort_unstable();
        keys.dedup();
        let affine = self.cfg.affine && self.point_weights.is_some();
        for g in keys {
            let rows: Vec<i64> = (0..ids.len() as i64)
                .filter(|&r| group(ids[r as usize]) == g)
                .collect();
            let at = Tensor::from_slice(&rows);
            let (cg, yg, wg) = (
                c.index_select(0, &at),
                want.index_select(0, &at),
                w.index_select(0, &at),
            );
            let grasp = self.first_grasp_hand(fit, g);
            let e = self.per_group_entry(fit, g, affine, opts);
            e.weight += wg.sum(Kind::Double).double_value(&[]);
            e.target += (&yg * wg.unsqueeze(1)).sum_dim_intlist(0, false, Kind::Double);
            if let (Some(ata), Some(atb), Some(points)) =
                (&mut e.ata, &mut e.atb, self.scene_points(&cg))
            {
                let n = rows.len() as i64;
                let own = points.narrow(1, SCENE_POINTS - 2, 2); // n × hands × xy
                // n × hands × xy × P: column j is P_j − P_own.
                let d = (points.unsqueeze(1) - own.unsqueeze(2)).transpose(2, 3);
                let x = yg.reshape([n, 2, 9]).narrow(2, 0, 2);
                let r = (x - &own).unsqueeze(-1);
                let ww = wg.reshape([n, 1, 1, 1]);
                let dt = match grasp {
                    // Dᵀ·M per hand, M = nnᵀ + ε·uuᵀ for the grasping hand (n across Ω's
                    // stick, u along it), the identity for the other.
                    Some(hand) => {
                        let axis = points.narrow(1, 2, 1) - points.narrow(1, 3, 1); // n × 1 × 2
                        let norm = axis
                            .square()
                            .sum_dim_intlist(2, true, Kind::Double)
                            .sqrt()
                            .clamp_min(1e-9);
                        let u = (axis / norm).squeeze_dim(1); // n × 2
                        let across = Tensor::stack(&[-u.select(1, 1), u.select(1, 0)], 1);
                        let outer = |v: &Tensor| v.unsqueeze(2).matmul(&v.unsqueeze(1));
                        let m = outer(&across) + outer(&u) * ALONG_WEIGHT; // n × 2 × 2
                        let eye = Tensor::eye(2, opts).expand([n, 2, 2], false);
                        let hands = if hand == 0 { [m, eye] } else { [eye, m] };
                        d.transpose(2, 3).matmul(&Tensor::stack(&hands, 1))
                    }
                    None => d.transpose(2, 3),
                };
                *ata += (dt.matmul(&d) * &ww).sum_dim_intlist(0, false, Kind::Double);
                *atb += (dt.matmul(&r) * &ww)
                    .sum_dim_intlist(0, false, Kind::Double)
                    .squeeze_dim(-1);
            }
        }
    }

    /// The grasping hand (0 left, 1 right) of group `g` when [`TargetFit::across`] applies to
    /// it: a grasp with no hand holding the stick yet (the holder's symbols).
    fn first_grasp_hand(&self, fit: &TargetFit, g: i64) -> Option<i64> {
        if !fit.across || !self.cfg.holder || !(0..ACTIONS).contains(&g) {
            return None;
        }
        match ActionId::from_id(g as u32)? {
            ActionId::GraspL => Some(0),
            ActionId::GraspR => Some(1),
            _ => None,
        }
    }

    fn per_group_entry<'f>(
        &self,
        fit: &'f mut TargetFit,
        g: i64,
        affine: bool,
        opts: (Kind, tch::Device),
    ) -> &'f mut GroupSums {
        let p = SCENE_POINTS;
        fit.per_group.entry(g).or_insert_with(|| GroupSums {
            weight: 0.0,
            target: Tensor::zeros([self.cfg.n_phi], opts),
            ata: affine.then(|| Tensor::zeros([2, p, p], opts)),
            atb: affine.then(|| Tensor::zeros([2, p], opts)),
        })
    }

    /// Sets φ*'s heads from `fit`: the weights on c's first n_c entries to zero; per group
    /// the base head's constant (its action's one-hot column, or the bias) to the weighted
    /// mean of φ at the phases' ends; with an affine target each hand's β to the solution
    /// of its normal equations, (DᵀD + λI)⁻¹Dᵀ(x − P_own) with λ = Σw·[`RIDGE_M`]² (at least
    /// 10⁻⁶·tr(DᵀD)/P): the own TCP's column of D is zero, and the stick's centre is nearly
    /// the mean of its ends, so that without the ridge a large weight on the ends against
    /// the centre would fit the training scenes' differences between Ω's readings. Returns
    /// the groups set; a group without weight keeps zeros.
    pub fn set_target_heads(&self, fit: &TargetFit) -> usize {
        let Some(head) = &self.target else {
            return 0;
        };
        let n_c = self.cfg.n_c;
        let mut set = 0;
        tch::no_grad(|| {
            let _ = head.ws.shallow_clone().zero_();
            if let Some(b) = &head.bs {
                let _ = b.shallow_clone().zero_();
            }
            if let Some(pw) = &self.point_weights {
                let _ = pw.ws.shallow_clone().zero_();
                if let Some(b) = &pw.bs {
                    let _ = b.shallow_clone().zero_();
                }
            }
            for (&g, s) in &fit.per_group {
                if s.weight <= 0.0 {
                    continue;
                }
                let mean = &s.target / s.weight;
                put(head, g, n_c, &mean);
                if let (Some(pw), Some(ata), Some(atb)) = (&self.point_weights, &s.ata, &s.atb) {
                    let p = SCENE_POINTS;
                    let beta: Vec<Tensor> = (0..2)
                        .map(|h| {
                            let a = ata.get(h);
                            let relative = a.trace().double_value(&[]) / p as f64 * 1e-6;
                            let ridge = relative.max(s.weight * RIDGE_M * RIDGE_M);
                            let a = &a + Tensor::eye(p, (Kind::Double, a.device())) * ridge;
                            Tensor::linalg_solve(&a, &atb.get(h), true)
                        })
                        .collect();
                    put(pw, g, n_c, &Tensor::cat(&beta, 0));
                }
                set += 1;
            }
        });
        set
    }
}

/// A head's constant for group `g`: the one-hot's column n_c + g, or the bias for the one
/// group of a head without the one-hot (g = −1).
fn put(head: &tch::nn::Linear, g: i64, n_c: i64, value: &Tensor) {
    let value = value.to_kind(head.ws.kind()).to_device(head.ws.device());
    if g < 0 {
        head.bs
            .as_ref()
            .expect("φ*'s heads have a bias")
            .shallow_clone()
            .copy_(&value);
    } else {
        head.ws.narrow(1, n_c + g, 1).copy_(&value.unsqueeze(1));
    }
}
