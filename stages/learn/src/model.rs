//! The whole network (Ω, C, ψ) and its training loss (paper §V-B, DESIGN.md §8), per variant.
//!
//! L = L_Δq + w_z L_z + w_v L_v per batch: L_Δq and L_v are summed over each trajectory's
//! steps and averaged over the batch's trajectories that carry labels (the paper's
//! per-trajectory L^(i); see [`V_FLOOR`]); L_z is
//! averaged over the batch's skeletons, feasible or not, so infeasible skeletons train L_z only.

use std::collections::BTreeMap;
use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::adapt::{Adapt, AdaptConfig};
use crate::energy::{Energy, EnergyConfig, energy, features_row_major, policy};
use crate::reason::{Reason, ReasonConfig};

/// The ablations of the paper's Table II.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Variant {
    Full,
    /// L_Δq with the identity for H_t (plain behaviour cloning).
    Mse,
    /// c_k = ĉ_k: no adaptation network.
    NoAdaptation,
    /// Ω without the bidirectional recurrence.
    NoRecurrent,
}

impl Variant {
    pub const ALL: [Variant; 4] = [
        Variant::Full,
        Variant::Mse,
        Variant::NoAdaptation,
        Variant::NoRecurrent,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::Mse => "mse",
            Variant::NoAdaptation => "no_adaptation",
            Variant::NoRecurrent => "no_recurrent",
        }
    }

    pub fn parse(s: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == s)
    }
}

/// The networks' sizes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelConfig {
    pub variant: Variant,
    /// Side of the square action-object images.
    pub image_size: i64,
    pub reason: ReasonConfig,
    pub adapt: AdaptConfig,
    pub energy: EnergyConfig,
}

impl ModelConfig {
    pub fn new(variant: Variant) -> Self {
        Self {
            variant,
            image_size: 64,
            reason: ReasonConfig {
                recurrent: variant != Variant::NoRecurrent,
                ..ReasonConfig::default()
            },
            adapt: AdaptConfig::default(),
            energy: EnergyConfig::default(),
        }
    }
}

/// The loss's weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossConfig {
    /// R = r·I of the policy (eq. 4); the data's step cost w‖Δq‖² is ½ΔqᵀRΔq with r = 2w.
    pub r: f64,
    /// Weight of the constraints' block in H_t, each block scaled by its largest eigenvalue
    /// along the trajectory: H_t = A_t/max_τ λ(A_τ) + η B_t/max_τ λ(B_τ) + γI with
    /// A = ∇²f + ∇²V and B = Σ∇h∇hᵀ (paper §V-B-1). Both scaled blocks peak at 1, so η = 1
    /// makes them commensurate; where B is active at the phase ends only (touch, grasp), a
    /// larger η lets those few steps outweigh the rest of the trajectory.
    pub eta: f64,
    pub gamma: f64,
    pub w_z: f64,
    pub w_v: f64,
    /// L_v's residuals r = v̄ + E − v** enter as the Huber loss h(r) = r² for |r| ≤ δ and
    /// δ(2|r| − δ) beyond: the squared loss of the paper near the labels, with the gradient of
    /// a residual bounded by 2δ. At the start of training E is O(n_E·σ²) ≈ 3 against labels
    /// of about 0.16, and the squared residuals' gradient through v̄ drags Ω's shared layers
    /// away from what z needs; `f64::INFINITY` gives the plain squared loss.
    pub v_delta: f64,
    /// Weight of the rest rows of L_Δq: at the state where a trajectory completed phase k, the
    /// phase's controller must stay (Δq = 0), because the executor switches to phase k + 1
    /// only once it has converged there (paper §IV: controllers that stabilise each phase).
    /// The MPC data has no step that says so: its next step already belongs to phase k + 1.
    /// One row per completed phase, in the identity metric (see `Inputs::new`); 0 leaves them
    /// out.
    pub rest: f64,
    /// Weight of E_{c_k} at the rest rows (the states where a trajectory completed phase k):
    /// the phase's energy is zero where the phase ends, so that the controller's descent on E
    /// has its minimum there (paper §IV-B: E is the phase's cost-to-go, v̄_k the rest).
    /// Unlike L_v along the path, it fixes E's value at one point and not its slope.
    pub w_end: f64,
    /// Noisy copies of each rest row: at q_end + ε (ε ~ N(0, `rest_noise`²) per joint) the
    /// phase's controller steps back, Δq = −ε, so that q_end is an attractor of the phase's
    /// field and not only a point where it vanishes. 0 copies leaves the rest rows as they are.
    pub rest_copies: usize,
    pub rest_noise: f64,
    /// Weight of ‖φ*(c_k) − φ(q_end)‖² at the rest rows for an anchored ψ (the phase's fixed
    /// point where its trajectories ended); 0 leaves φ* to L_Δq.
    pub w_target: f64,
    /// The target of an arm that the phase does not move (neither the action's arm nor the
    /// one holding the stick) is its features at the switch into the phase, p_k, instead of
    /// where the phase ended: the rollouts leave such an arm drifting with the noise.
    pub idle_start: bool,
    /// Weight of Ω's auxiliary scene loss: ‖g − g*‖² (m²) of each image's geometry head
    /// against the scene's geometry (`dataset::SCENE_GEOMETRY`) over the entries its masks
    /// show (`dataset::geometry_mask`), mean over images; needs Ω's
    /// [`crate::reason::ReasonConfig::geometry`]. 0 leaves it out.
    pub w_scene: f64,
    /// The images show end 1 beside a grasp's stick (`dataset::image_objects`), so the scene
    /// loss labels a grasp's image with the ends too.
    pub grasp_end1: bool,
    /// L_z's label of a feasible skeleton is the data's z* raised to 1/τ, τ this temperature
    /// ([`z_label`]); 1 is the data's z* itself. Infeasible skeletons keep 0.
    pub z_temperature: f64,
}

/// The label L_z trains z towards for the data's z* = exp(−V₁/s) (s the lgp stage's
/// `cost_scale`; 0 for an infeasible skeleton) at temperature `tau`: z*^(1/τ) = exp(−V₁/(sτ)),
/// 0 staying 0. A τ above 1 lifts the costly feasible skeletons' labels away from the
/// infeasible ones' 0 and keeps their order.
pub fn z_label(z_star: f64, tau: f64) -> f64 {
    if tau == 1.0 || z_star <= 0.0 {
        z_star
    } else {
        z_star.powf(1.0 / tau)
    }
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            r: 2.0,
            eta: 1.0,
            gamma: 0.01,
            w_z: 1.0,
            w_v: 0.001,
            v_delta: 0.1,
            rest: 1.0,
            w_end: 0.0,
            rest_copies: 0,
            rest_noise: 0.03,
            w_target: 0.0,
            idle_start: false,
            w_scene: 0.0,
            grasp_end1: true,
            z_temperature: 1.0,
        }
    }
}

#[derive(Debug)]
pub struct Model {
    pub vs: nn::VarStore,
    pub cfg: ModelConfig,
    reason: Reason,
    adapt: Option<Adapt>,
    energy: Energy,
}

/// The loss of one batch and its parts (scalars).
#[derive(Debug)]
pub struct Losses {
    pub total: Tensor,
    pub dq: Tensor,
    pub z: Tensor,
    pub v: Tensor,
    /// The rest rows' terms per trajectory, weighted: w_end·ΣE_{c_k} plus, for an anchored ψ,
    /// w_target·Σ‖φ* − φ(q_end)‖² ([`LossConfig::w_end`], [`LossConfig::w_target`]).
    pub end: Tensor,
    /// Ω's auxiliary scene loss, unweighted ([`LossConfig::w_scene`]; 0 without the head or
    /// the batch's geometry).
    pub scene: Tensor,
    /// Ω's z per skeleton (B), for the feasibility accuracy.
    pub z_pred: Tensor,
}

impl Model {
    /// A freshly initialised model; its parameters are drawn from libtorch's generator, which
    /// `tch::manual_seed` seeds.
    pub fn new(cfg: ModelConfig, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let reason = Reason::new(&(&root / "omega"), cfg.reason, cfg.image_size);
        let adapt = (cfg.variant != Variant::NoAdaptation)
            .then(|| Adapt::new(&(&root / "adapt"), cfg.adapt));
        let energy = Energy::new(&(&root / "psi"), cfg.energy);
        Self {
            vs,
            cfg,
            reason,
            adapt,
            energy,
        }
    }

    pub fn energy(&self) -> &Energy {
        &self.energy
    }

    pub fn reason(&self) -> &Reason {
        &self.reason
    }

    /// Controller parameters c per (trajectory, phase) of `x`: C over Ω's ĉ and the switches'
    /// observations, or ĉ itself without adaptation. Also returns Ω's outputs.
    pub fn parameters(&self, x: &Inputs) -> (crate::reason::Reasoned, Tensor) {
        let om = self.reason.forward(&x.images, &x.action_ids, &x.lengths);
        let c_hat = om.c_hat.index_select(0, &x.c_index);
        let c = match &self.adapt {
            Some(a) if x.n_traj > 0 => a.forward(&c_hat, &x.p, &x.traj_lengths),
            _ => c_hat,
        };
        let c = match &om.points {
            Some(points) => {
                let points = points.index_select(0, &x.c_index);
                let stick = self.cfg.energy.rigid_touch.then(|| {
                    carried_sticks(
                        &points,
                        &x.p,
                        &x.action_ids.index_select(0, &x.c_index),
                        &x.traj_lengths,
                    )
                });
                with_points(&c, &points, &x.p, stick.as_ref())
            }
            None => c,
        };
        let c = (1..=self.cfg.energy.next_blocks()).fold(c, |c, ahead| {
            let next = next_actions(&x.action_ids, &x.lengths, ahead as usize);
            with_action(
                &c,
                &next.index_select(0, &x.c_index),
                crate::energy::NEXT_WIDTH,
            )
        });
        let c = if self.cfg.energy.action {
            let ids = self.phase_ids(&x.action_ids, &x.lengths);
            with_action(
                &c,
                &ids.index_select(0, &x.c_index),
                self.cfg.energy.phase_symbols(),
            )
        } else {
            c
        };
        (om, c)
    }

    /// Each image's phase symbol ([`phase_symbol`]; the action id without
    /// `EnergyConfig::holder`): `action_ids` (ΣK) skeleton after skeleton, of `lengths`.
    fn phase_ids(&self, action_ids: &Tensor, lengths: &[i64]) -> Tensor {
        if !self.cfg.energy.holder {
            return action_ids.shallow_clone();
        }
        per_phase(action_ids, lengths, |skeleton, j| {
            phase_symbol(skeleton, j, true)
        })
    }

    /// Adds `x`'s phase ends to the least-squares fit of φ*'s heads
    /// ([`crate::target_fit`]): each end's c, φ at the end (the target loss's target), its
    /// weight and its phase's symbol.
    pub fn accumulate_target_fit(&self, fit: &mut crate::target_fit::TargetFit, x: &Inputs) {
        let rest = x.rows - x.transitions;
        if x.n_traj == 0 || rest == 0 {
            return;
        }
        tch::no_grad(|| {
            let (_, c) = self.parameters(x);
            let ends = x.trans_c.narrow(0, x.transitions, rest);
            let actions = self
                .phase_ids(&x.action_ids, &x.lengths)
                .index_select(0, &x.c_index)
                .index_select(0, &ends);
            self.energy.accumulate_target_fit(
                fit,
                &c.index_select(0, &ends),
                &x.end_target,
                &x.weight.narrow(0, x.transitions, rest),
                &actions,
            );
        });
    }

    pub fn losses(&self, x: &Inputs, lc: &LossConfig) -> Losses {
        let (om, c) = self.parameters(x);
        let l_z = (&om.z - &x.z_star).square().mean(om.z.kind());
        let zero = || Tensor::zeros([], (om.z.kind(), om.z.device()));
        let (l_dq, l_v, l_end) = if x.n_traj == 0 {
            (zero(), zero(), zero())
        } else {
            let c_t = c.index_select(0, &x.trans_c);
            let (psi, j) = self
                .energy
                .forward_with_jacobian(&x.phi_prev, &c_t, &x.dphi_prev);
            let d = policy(&psi, &j, lc.r) - &x.dq;
            let quad = if self.cfg.variant == Variant::Mse {
                d.square().sum_dim_intlist(1, false, d.kind())
            } else {
                d.unsqueeze(1)
                    .matmul(&x.h)
                    .matmul(&d.unsqueeze(-1))
                    .flatten(0, -1)
            };
            let n = (x.n_traj - x.broken_trajectories).max(1) as f64;
            let l_dq = (quad * &x.weight).sum(d.kind()) / n;
            let e_next = energy(&self.energy.forward(&x.phi_next, &c_t));
            let v_bar = om.v_bar.index_select(0, &x.trans_v_bar);
            let l_v = (huber(&(v_bar + e_next - &x.v), lc.v_delta) * &x.v_weight).sum(d.kind()) / n;
            let rest = x.rows - x.transitions;
            let l_end = if rest > 0 {
                let e_rest = energy(&psi.narrow(0, x.transitions, rest));
                let w = x.weight.narrow(0, x.transitions, rest);
                let mut l = (e_rest * &w).sum(d.kind()) / n * lc.w_end;
                if let Some(t) = self.energy.target_at(
                    &x.phi_prev.narrow(0, x.transitions, rest),
                    &c_t.narrow(0, x.transitions, rest),
                ) && lc.w_target > 0.0
                {
                    let miss = (t - &x.end_target)
                        .square()
                        .sum_dim_intlist(1, false, d.kind());
                    l += (miss * &w).sum(d.kind()) / n * lc.w_target;
                }
                l
            } else {
                zero()
            };
            (l_dq, l_v, l_end)
        };
        let l_scene = match (&om.geometry, &x.geometry) {
            (Some(g), Some((want, shown))) => ((g - want).square() * shown)
                .sum_dim_intlist(1, false, g.kind())
                .mean(g.kind()),
            _ => zero(),
        };
        let total = &l_dq + &l_z * lc.w_z + &l_v * lc.w_v + &l_end + &l_scene * lc.w_scene;
        Losses {
            total,
            dq: l_dq,
            z: l_z,
            v: l_v,
            end: l_end,
            scene: l_scene,
            z_pred: om.z,
        }
    }

    /// Ω on a batch of skeletons: their action-object images (ΣK × channels × H × W,
    /// skeleton after skeleton), action ids (ΣK) and lengths K.
    pub fn reason_batch(
        &self,
        images: &Tensor,
        action_ids: &Tensor,
        lengths: &[i64],
    ) -> crate::reason::Reasoned {
        self.reason.forward(images, action_ids, lengths)
    }

    /// c_k of one execution from Ω's ĉ_{1:k} (k × n_c) and the switches' p_{1:k} = φ(q)
    /// (k × n_φ): the adaptation network's last output, or ĉ_k without adaptation; with the
    /// skeleton's scene `points` (8, Ω's [`crate::reason::Reasoned::points`]) it ends in ψ's
    /// scene points ([`with_points`]); with [`crate::energy::EnergyConfig::action`] then in
    /// the one-hot of the phase's symbol ([`with_action`], [`phase_symbol`] of `actions`, the
    /// skeleton's action ids, at least up to and including phase k's), after the next
    /// phase's action with [`crate::energy::EnergyConfig::rigid_lever`] ([`next_actions`];
    /// `actions` then the whole skeleton's).
    pub fn adapt(
        &self,
        c_hat: &Tensor,
        p: &Tensor,
        points: Option<&Tensor>,
        actions: &[i64],
    ) -> Tensor {
        let k = c_hat.size()[0];
        let c = match &self.adapt {
            Some(a) => a.forward(c_hat, p, &[k]),
            None => c_hat.shallow_clone(),
        };
        let c = c.narrow(0, k - 1, 1);
        let c = match points {
            Some(pts) => {
                let stick = self.cfg.energy.rigid_touch.then(|| {
                    let rows = p.narrow(0, 0, k);
                    let ids = Tensor::from_slice(&actions[..k as usize]).to_device(p.device());
                    let all =
                        carried_sticks(&pts.unsqueeze(0).expand([k, -1], false), &rows, &ids, &[k]);
                    all.narrow(0, k - 1, 1)
                });
                with_points(
                    &c,
                    &pts.unsqueeze(0),
                    &p.narrow(0, k - 1, 1),
                    stick.as_ref(),
                )
            }
            None => c,
        };
        // Phase k's index is k − 1: the next phases' are k, k + 1.
        let c = (0..self.cfg.energy.next_blocks()).fold(c, |c, i| {
            let next = actions
                .get((k + i) as usize)
                .copied()
                .unwrap_or(crate::energy::ACTIONS);
            with_action(
                &c,
                &Tensor::from_slice(&[next]).to_device(c.device()),
                crate::energy::NEXT_WIDTH,
            )
        });
        let c = if self.cfg.energy.action {
            let e = &self.cfg.energy;
            let symbol = phase_symbol(actions, k as usize - 1, e.holder);
            with_action(
                &c,
                &Tensor::from_slice(&[symbol]).to_device(c.device()),
                e.phase_symbols(),
            )
        } else {
            c
        };
        c.get(0)
    }

    /// Writes every parameter as safetensors, under its PyTorch-style name; `path` must end
    /// in `.safetensors` (libtorch's own format otherwise, which Python's torch cannot read
    /// without the C++ module loader).
    pub fn save(&self, path: &std::path::Path) -> Result<(), tch::TchError> {
        if path.extension().and_then(|e| e.to_str()) != Some("safetensors") {
            return Err(tch::TchError::FileFormat(format!(
                "{}: a checkpoint's name must end in .safetensors",
                path.display()
            )));
        }
        self.vs.save(path)
    }

    /// Reads parameters written by [`Model::save`] into this model. The names and shapes
    /// must match this model's, or it is an error naming the first that does not (libtorch's
    /// own copy aborts the process on a shape it cannot take).
    pub fn load(&mut self, path: &std::path::Path) -> Result<(), tch::TchError> {
        let saved: BTreeMap<String, Vec<i64>> = Tensor::read_safetensors(path)?
            .into_iter()
            .map(|(name, t)| (name, t.size()))
            .collect();
        let ours: BTreeMap<String, Vec<i64>> = self
            .vs
            .variables()
            .into_iter()
            .map(|(name, t)| (name, t.size()))
            .collect();
        for (name, shape) in &ours {
            match saved.get(name) {
                None => {
                    return Err(tch::TchError::FileFormat(format!(
                        "the checkpoint has no tensor {name} ({shape:?} in this model: another model's settings or version?)"
                    )));
                }
                Some(s) if s != shape => {
                    return Err(tch::TchError::FileFormat(format!(
                        "the checkpoint's {name} is {s:?}, this model's {shape:?} (another model's settings or version?)"
                    )));
                }
                _ => {}
            }
        }
        if let Some(extra) = saved.keys().find(|k| !ours.contains_key(*k)) {
            return Err(tch::TchError::FileFormat(format!(
                "the checkpoint has a tensor {extra} that this model does not (another model's settings or version?)"
            )));
        }
        self.vs.load(path)
    }
}

/// c (rows × n_c) with ψ's scene points after it (`crate::energy::EnergyConfig::points`):
/// the skeleton's goal, stick centre, end 1 and end 2 (`points`, rows × 8) and both TCPs'
/// (x, y) in the row's p_k = φ(q) at the switch into its phase (`p`, rows × n_φ). With
/// `stick` (rows × 6, each row's stick ends in 3-D at its switch, [`carried_sticks`];
/// `crate::energy::EnergyConfig::rigid_touch`) the stick's points are the carried stick's,
/// and p_k and the ends follow the TCPs (`crate::energy::RIGID_WIDTH`).
pub(crate) fn with_points(
    c: &Tensor,
    points: &Tensor,
    p: &Tensor,
    stick: Option<&Tensor>,
) -> Tensor {
    let tcps = Tensor::cat(&[p.narrow(1, 0, 2), p.narrow(1, 9, 2)], 1);
    let Some(ends) = stick else {
        return Tensor::cat(&[c, points, &tcps], 1);
    };
    let (e1, e2) = (ends.narrow(1, 0, 2), ends.narrow(1, 3, 2));
    let centre = (&e1 + &e2) * 0.5;
    Tensor::cat(
        &[
            c,
            &points.narrow(1, 0, 2),
            &centre,
            &e1,
            &e2,
            &tcps,
            p,
            ends,
        ],
        1,
    )
}

/// Per (trajectory, phase) row, the stick's ends in 3-D at the switch into the phase
/// ([`crate::rigid::carried_stick`]; rows × 6, no gradient): from each row's Ω points
/// (`points`, rows × 8: the goal, centre, end 1, end 2), switch φ (`p`, rows × n_φ) and action
/// id (`actions`, rows), the rows trajectory after trajectory, `lengths` phases each.
pub(crate) fn carried_sticks(
    points: &Tensor,
    p: &Tensor,
    actions: &Tensor,
    lengths: &[i64],
) -> Tensor {
    let (pts, sw) = (crate::to_f64(points), crate::to_f64(p));
    let ids = Vec::<i64>::try_from(actions.to_device(Device::Cpu)).expect("i64 action ids");
    let n = world::features::N_FEATURES;
    let mut out: Vec<f64> = Vec::with_capacity(ids.len() * 6);
    let mut r0 = 0usize;
    for &k in lengths {
        let k = k as usize;
        let ends = [
            [pts[r0 * 8 + 4], pts[r0 * 8 + 5]],
            [pts[r0 * 8 + 6], pts[r0 * 8 + 7]],
        ];
        for phase in 0..k {
            let at = crate::rigid::carried_stick(
                ends,
                &sw[r0 * n..(r0 + k) * n],
                &ids[r0..r0 + k],
                phase,
            );
            out.extend(at.iter().flatten());
        }
        r0 += k;
    }
    Tensor::from_slice(&out)
        .reshape([ids.len() as i64, 6])
        .to_kind(points.kind())
        .to_device(points.device())
}

/// Each image's action `ahead` phases on (`crate::energy::EnergyConfig::rigid_lever`, 1 the
/// next): the action id of that phase in its skeleton, or `crate::energy::ACTIONS` beyond the
/// last; `action_ids` (ΣK) skeleton after skeleton, of `lengths`.
pub(crate) fn next_actions(action_ids: &Tensor, lengths: &[i64], ahead: usize) -> Tensor {
    per_phase(action_ids, lengths, |skeleton, j| {
        skeleton
            .get(j + ahead)
            .copied()
            .unwrap_or(crate::energy::ACTIONS)
    })
}

/// `f(skeleton, j)` for each phase j of each skeleton of `action_ids` (ΣK, skeleton after
/// skeleton, of `lengths`), as a ΣK tensor on `action_ids`' device.
fn per_phase(action_ids: &Tensor, lengths: &[i64], f: impl Fn(&[i64], usize) -> i64) -> Tensor {
    let ids = Vec::<i64>::try_from(action_ids.to_device(Device::Cpu))
        .expect("action ids are a 1-D i64 tensor");
    let mut out = Vec::with_capacity(ids.len());
    let mut at = 0;
    for &k in lengths {
        let skeleton = &ids[at..at + k as usize];
        out.extend((0..skeleton.len()).map(|j| f(skeleton, j)));
        at += k as usize;
    }
    Tensor::from_slice(&out).to_device(action_ids.device())
}

/// The symbol of phase `k` (0-based) of a skeleton of `actions` (action ids): the action id,
/// and with `holder` plus `ACTIONS`·h, h the hand that holds the stick as the phase begins (0
/// none, 1 left, 2 right: the last grasp's before phase k).
pub fn phase_symbol(actions: &[i64], k: usize, holder: bool) -> i64 {
    use schemas::skeletons::ActionId;
    let action = actions[k];
    if !holder {
        return action;
    }
    let h = actions[..k]
        .iter()
        .rev()
        .find_map(|&a| match ActionId::from_id(a as u32) {
            Some(ActionId::GraspL) => Some(1),
            Some(ActionId::GraspR) => Some(2),
            _ => None,
        })
        .unwrap_or(0);
    action + crate::energy::ACTIONS * h
}

/// c (rows × …) with the one-hot of each row's phase symbol (`symbols`, rows, i64, below
/// `width`) after it (`crate::energy::EnergyConfig::action`).
pub(crate) fn with_action(c: &Tensor, symbols: &Tensor, width: i64) -> Tensor {
    let onehot = symbols
        .one_hot(width)
        .to_kind(c.kind())
        .to_device(c.device());
    Tensor::cat(&[c, &onehot], 1)
}

/// h(r) = r² for |r| ≤ δ, δ(2|r| − δ) beyond (see [`LossConfig::v_delta`]), elementwise:
/// with a = |r| and m = min(a, δ), h = m(2a − m).
pub(crate) fn huber(r: &Tensor, delta: f64) -> Tensor {
    let a = r.abs();
    let m = a.clamp_max(delta);
    &m * (a * 2.0 - &m)
}

/// A batch as the network's tensors: the skeletons' images and labels, and per transition
/// φ(q_{t−1}), ∂φ/∂q, φ(q_{t−1} + Δq**), the targets and H_t (scaled per trajectory, see
/// [`LossConfig::eta`]).
#[derive(Debug)]
pub struct Inputs {
    pub images: Tensor,
    /// ΣK × `dataset::SCENE_GEOMETRY`: each image's scene geometry (its example's, once per
    /// action), and which entries of it the image's masks show (`dataset::geometry_mask`, 0/1);
    /// `None` for a batch without geometry.
    pub geometry: Option<(Tensor, Tensor)>,
    pub action_ids: Tensor,
    pub lengths: Vec<i64>,
    /// L_z's label per example: [`z_label`] of the data's z* at [`LossConfig::z_temperature`].
    pub z_star: Tensor,
    pub feasible: Tensor,
    pub n_traj: i64,
    /// K of each trajectory's skeleton.
    pub traj_lengths: Vec<i64>,
    /// Per (trajectory, phase): the row of Ω's outputs (its example's phase).
    pub c_index: Tensor,
    /// Per (trajectory, phase): p_k = φ(q) at the switch into the phase (before its noise).
    pub p: Tensor,
    /// Per transition: its (trajectory, phase) row and its example's Ω row for v̄_{k(t)}.
    pub trans_c: Tensor,
    pub trans_v_bar: Tensor,
    pub phi_prev: Tensor,
    pub dphi_prev: Tensor,
    pub phi_next: Tensor,
    pub dq: Tensor,
    pub v: Tensor,
    pub h: Tensor,
    /// L_Δq's weight per row: 1, or 0 for a step whose Δq** is not the step's answer (QP
    /// failed or cut short); [`LossConfig::rest`] for a rest row.
    pub weight: Tensor,
    /// L_v's weight per row: the step's L_Δq weight, 0 for a rest row.
    pub v_weight: Tensor,
    /// Per rest row: the target of the w_target term, φ(q_end) of the phase's end (before any
    /// rest copy's noise), with [`LossConfig::idle_start`] the idle arm's part from p_k.
    pub end_target: Tensor,
    /// The data's transitions (the rows before the rest rows).
    pub transitions: i64,
    /// Rows in all: the transitions, then one rest row per completed phase.
    pub rows: i64,
    /// Trajectories left out of L_Δq and L_v because a v** is below [`V_FLOOR`].
    pub broken_trajectories: i64,
}

/// Which arms (left, right) phase `phase` of a skeleton with action ids `actions` moves: the
/// action's own arm (a touch or a grasp), and the arm holding the stick during the phase (the
/// last grasp before it), which carries the stick to a touch or to the other hand.
pub fn moving_arms(actions: &[i64], phase: usize) -> [bool; 2] {
    use schemas::skeletons::ActionId;
    let arm = |id: i64| match ActionId::from_id(id as u32) {
        Some(ActionId::TouchL | ActionId::GraspL) => Some(0),
        Some(ActionId::TouchR | ActionId::GraspR) => Some(1),
        _ => None,
    };
    let grasp = |id: i64| {
        matches!(
            ActionId::from_id(id as u32),
            Some(ActionId::GraspL | ActionId::GraspR)
        )
    };
    let mut moving = [false; 2];
    if let Some(a) = arm(actions[phase]) {
        moving[a] = true;
    }
    if let Some(h) = actions[..phase].iter().rev().find(|&&id| grasp(id)) {
        moving[arm(*h).expect("a grasp has an arm")] = true;
    }
    moving
}

/// The lowest v** taken as a cost-to-go: costs are non-negative, and the KODP model's own
/// error near the path is far below 0.01 (the data's median v** is 0.16).
pub const V_FLOOR: f64 = -0.01;

impl Inputs {
    /// `kind`: of the float tensors (the parameters' kind: f32 to train, f64 in tests).
    pub fn new(
        b: &dataset::Batch,
        image_size: i64,
        lc: &LossConfig,
        device: Device,
        kind: Kind,
    ) -> Inputs {
        use dataset::{CHANNELS, DOF, flags};
        let n_phi = world::features::N_FEATURES;
        let f32s = |v: &[f32], shape: &[i64]| {
            Tensor::from_slice(v)
                .reshape(shape)
                .to_device(device)
                .to_kind(kind)
        };
        let i64s = |v: &[i64]| Tensor::from_slice(v).to_device(device);
        let k_total: i64 = b.lengths.iter().sum();
        let starts: Vec<i64> = b
            .lengths
            .iter()
            .scan(0, |s, &k| {
                let at = *s;
                *s += k;
                Some(at)
            })
            .collect();
        let n = b.phase.len();
        let n_traj = b.trajectory_steps.len();
        let mut traj_lengths = Vec::with_capacity(n_traj);
        let mut c_index = Vec::new();
        let mut p = Vec::new();
        let mut trans_c = Vec::with_capacity(n);
        let mut trans_v_bar = Vec::with_capacity(n);
        let mut trans_traj = Vec::with_capacity(n);
        let mut phi_prev = Vec::with_capacity(n * n_phi);
        let mut dphi_prev = Vec::with_capacity(n * n_phi * DOF);
        let mut phi_next = Vec::with_capacity(n * n_phi);
        let mut weight = Vec::with_capacity(n);
        let mut broken_trajectories = 0i64;
        // (last step of the phase, its c row, its v̄ row, trajectory) per rest row.
        let mut rest: Vec<(usize, i64, i64, usize)> = Vec::new();
        let q_at =
            |t: usize| -> [f64; DOF] { std::array::from_fn(|j| f64::from(b.q_prev[t * DOF + j])) };
        let q_after = |t: usize| -> [f64; DOF] {
            std::array::from_fn(|j| f64::from(b.q_prev[t * DOF + j]) + f64::from(b.dq[t * DOF + j]))
        };
        let mut t0 = 0usize;
        for (j, (&e, &steps)) in b
            .trajectory_example
            .iter()
            .zip(&b.trajectory_steps)
            .enumerate()
        {
            let (e, steps) = (e as usize, steps as usize);
            let k = b.lengths[e];
            traj_lengths.push(k);
            let row0 = c_index.len() as i64;
            for phase in 0..k {
                c_index.push(starts[e] + phase);
                // p_k: the configuration at the switch into phase k before that step's noise,
                // as the executor observes it: x_0 = q_home for the first phase (every
                // rollout starts there), q_{t−1} + Δq**_{t−1} after the last step of the
                // phase before. A phase the trajectory never reached gets its last state (no
                // transition uses that c).
                let first = (t0..t0 + steps).find(|&t| b.phase[t] == phase);
                let q = match first {
                    Some(t) if t == t0 => world::q_home(),
                    Some(t) => q_after(t - 1),
                    None if steps == 0 => world::q_home(),
                    None => q_after(t0 + steps - 1),
                };
                let (f, _) = features_row_major(&q);
                p.extend(f.map(|v| v as f32));
            }
            // A cost-to-go is a sum of non-negative costs: a trajectory with a v** below
            // V_FLOOR was driven by a broken quadratic model (they reach −7e6 in the medium
            // data), so neither its steps nor its values are labels; it trains L_z only.
            let broken = (t0..t0 + steps).any(|t| f64::from(b.v[t]) < V_FLOOR);
            broken_trajectories += i64::from(broken);
            for t in t0..t0 + steps {
                trans_c.push(row0 + b.phase[t]);
                trans_v_bar.push(starts[e] + b.phase[t]);
                trans_traj.push(j as i64);
                let q = q_at(t);
                let (f, jac) = features_row_major(&q);
                phi_prev.extend(f.map(|v| v as f32));
                dphi_prev.extend(jac.map(|v| v as f32));
                let (f, _) = features_row_major(&q_after(t));
                phi_next.extend(f.map(|v| v as f32));
                let bad = b.flags[t] & (flags::QP_FAILED | flags::NOT_CONVERGED) != 0;
                weight.push(if bad || broken { 0.0f32 } else { 1.0 });
            }
            // Rest rows: where the trajectory completed a phase (moved on to the next one,
            // or, for the last phase, completed the skeleton), Δq = 0 under that phase's c.
            for phase in 0..k {
                let last = (t0..t0 + steps).rev().find(|&t| b.phase[t] == phase);
                let done = if phase + 1 < k {
                    (t0..t0 + steps).any(|t| b.phase[t] > phase)
                } else {
                    b.trajectory_completed[j]
                };
                if let (Some(t), true) = (last, done) {
                    rest.push((t, row0 + phase, starts[e] + phase, j));
                }
            }
            t0 += steps;
        }
        // The w_target term's target per rest row (copies included).
        let mut end_target: Vec<f32> =
            Vec::with_capacity(rest.len() * (1 + lc.rest_copies) * n_phi);
        for &(t, c_row, v_row, j) in &rest {
            let (mut f, _) = features_row_major(&q_after(t));
            if lc.idle_start {
                let e = b.trajectory_example[j] as usize;
                let phase = (v_row - starts[e]) as usize;
                let moving = moving_arms(
                    &b.action_ids[starts[e] as usize..][..b.lengths[e] as usize],
                    phase,
                );
                let at = c_row as usize * n_phi;
                for (arm, moves) in moving.iter().enumerate() {
                    if !moves {
                        let half = n_phi / 2;
                        for i in arm * half..(arm + 1) * half {
                            f[i] = f64::from(p[at + i]);
                        }
                    }
                }
            }
            for _ in 0..=lc.rest_copies {
                end_target.extend(f.map(|v| v as f32));
            }
        }
        let mut v_weight = weight.clone();
        let mut dq_rows = b.dq.clone();
        let rest_rows = rest.len() * (1 + lc.rest_copies);
        for (r, &(t, c_row, v_row, _)) in rest.iter().enumerate() {
            let mut rng =
                world::rng::SplitMix64::new(0x5EED ^ (r as u64).wrapping_mul(0x9E37_79B9));
            for copy in 0..=lc.rest_copies {
                let mut q = q_after(t);
                let mut back = [0.0f32; DOF];
                if copy > 0 {
                    for j in 0..DOF {
                        let e = lc.rest_noise * rng.gaussian();
                        q[j] += e;
                        back[j] = -e as f32;
                    }
                }
                let (f, jac) = features_row_major(&q);
                phi_prev.extend(f.map(|v| v as f32));
                dphi_prev.extend(jac.map(|v| v as f32));
                phi_next.extend(f.map(|v| v as f32));
                trans_c.push(c_row);
                trans_v_bar.push(v_row);
                dq_rows.extend(back);
                weight.push(weight[t] * lc.rest as f32);
                v_weight.push(0.0);
            }
        }
        let mut v_rows = b.v.clone();
        v_rows.extend(std::iter::repeat_n(0.0f32, rest_rows));
        let rows = (n + rest_rows) as i64;
        let ni = n as i64;
        let h = tch::no_grad(|| {
            let a = f32s(&b.hess_cost, &[ni, DOF as i64, DOF as i64]);
            let bh = f32s(&b.hess_h, &[ni, DOF as i64, DOF as i64]);
            // Each block over its largest eigenvalue along its trajectory (0 stays 0; the
            // blocks are positive semidefinite, so the zeros the maximum starts from are
            // below every eigenvalue that counts).
            let scaled = |m: &Tensor| {
                if ni == 0 {
                    return m.shallow_clone();
                }
                let top = Vec::<f64>::try_from(
                    m.linalg_eigvalsh("L")
                        .amax(&[1i64][..], false)
                        .to_kind(Kind::Double),
                )
                .expect("a vector of eigenvalues");
                let mut per = vec![0.0f64; n_traj];
                for (t, &j) in trans_traj.iter().enumerate() {
                    per[j as usize] = per[j as usize].max(top[t]);
                }
                let s: Vec<f64> = trans_traj
                    .iter()
                    .map(|&j| per[j as usize].max(1e-12))
                    .collect();
                let s = Tensor::from_slice(&s).to_device(device).to_kind(kind);
                m / s.reshape([ni, 1, 1])
            };
            let eye = Tensor::eye(DOF as i64, (Kind::Float, device)).to_kind(kind);
            // The rest rows in the identity metric: the stored H of the phase's last step
            // weighs the directions along the path, where the cost is flat, by γ only, which
            // would let a controller that does not stop cost almost nothing.
            let rest_h = eye.unsqueeze(0).repeat([rest_rows as i64, 1, 1]);
            Tensor::cat(
                &[scaled(&a) + scaled(&bh) * lc.eta + &eye * lc.gamma, rest_h],
                0,
            )
        });
        let g = dataset::SCENE_GEOMETRY;
        let geometry = (b.geometry.len() == b.lengths.len() * g).then(|| {
            let per_image: Vec<f32> = b
                .lengths
                .iter()
                .enumerate()
                .flat_map(|(e, &k)| {
                    std::iter::repeat_n(&b.geometry[e * g..(e + 1) * g], k as usize).flatten()
                })
                .copied()
                .collect();
            let shown: Vec<f32> = b
                .action_ids
                .iter()
                .flat_map(|&id| {
                    let a = schemas::skeletons::ActionId::from_id(id as u32)
                        .expect("a batch's action ids are the dataset's");
                    dataset::geometry_mask(a, lc.grasp_end1).map(|m| if m { 1.0f32 } else { 0.0 })
                })
                .collect();
            (
                f32s(&per_image, &[k_total, g as i64]),
                f32s(&shown, &[k_total, g as i64]),
            )
        });
        Inputs {
            images: f32s(
                &b.images,
                &[k_total, CHANNELS as i64, image_size, image_size],
            ),
            geometry,
            action_ids: i64s(&b.action_ids),
            lengths: b.lengths.clone(),
            z_star: f32s(
                &b.z_star
                    .iter()
                    .map(|&z| z_label(f64::from(z), lc.z_temperature) as f32)
                    .collect::<Vec<_>>(),
                &[b.lengths.len() as i64],
            ),
            feasible: f32s(&b.feasible, &[b.lengths.len() as i64]),
            n_traj: n_traj as i64,
            traj_lengths,
            c_index: i64s(&c_index),
            p: f32s(&p, &[c_index.len() as i64, n_phi as i64]),
            trans_c: i64s(&trans_c),
            trans_v_bar: i64s(&trans_v_bar),
            phi_prev: f32s(&phi_prev, &[rows, n_phi as i64]),
            dphi_prev: f32s(&dphi_prev, &[rows, n_phi as i64, DOF as i64]),
            phi_next: f32s(&phi_next, &[rows, n_phi as i64]),
            dq: f32s(&dq_rows, &[rows, DOF as i64]),
            v: f32s(&v_rows, &[rows]),
            h,
            weight: f32s(&weight, &[rows]),
            v_weight: f32s(&v_weight, &[rows]),
            end_target: f32s(&end_target, &[rest_rows as i64, n_phi as i64]),
            transitions: ni,
            rows,
            broken_trajectories,
        }
    }
}
