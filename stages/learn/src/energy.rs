//! The energy network ψ(φ(q), c) and the energy policy of paper eq. 4 (DESIGN.md §8).
//!
//! ψ is an MLP over [φ, c] with softplus hidden layers (C², so that its Jacobian is
//! differentiable again) and a linear output in R^{n_E}; E_c(q) = ½‖ψ‖². The policy is
//! Δq = −(R + JᵀJ)⁻¹ Jᵀψ with J = (∂ψ/∂φ)(∂φ/∂q). J is written out in closed form (∂φ/∂q
//! pushed through the layers' weights and the softplus derivatives, a sigmoid), so it is an
//! ordinary part of the autograd graph: a loss on Δq trains the weights through J without a double
//! backward. ∂φ/∂q is data (the world crate's kinematics), not a network output.

use tch::{Kind, Tensor, nn};

/// Sizes of ψ (DESIGN.md §8's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnergyConfig {
    /// Task-space features φ(q) (world::features::N_FEATURES).
    pub n_phi: i64,
    /// Controller parameters c.
    pub n_c: i64,
    /// Width of each hidden layer.
    pub hidden: i64,
    /// Hidden layers.
    pub layers: usize,
    /// Output features n_E of f (ψ has the target gain's rows beside, see [`Energy::outputs`]).
    pub n_e: i64,
    /// ψ(φ, c) = f(φ, c) − f(φ*(c), c) with a learnt target φ*(c) (a linear head on c): E
    /// has its zero, the controller's fixed point, at φ*. A departure from the paper's plain
    /// MLP (issue 14): off here, on in the train stage's defaults (`anchored`).
    pub anchored: bool,
    /// The target φ*(c) enters ψ detached: only the target loss at the phases' ends
    /// ([`crate::model::LossConfig::w_target`]) trains it, not L_Δq, which would move the
    /// fixed point to wherever a time-invariant field fits the constant-speed data best.
    pub detach_target: bool,
    /// κ of an anchored ψ: ψ gains the rows √κ·(x(φ) − x(φ*(c))) of both arms' TCPs x (or
    /// of all of φ's points, [`EnergyConfig::gain_rows`]), so
    /// that E has a bowl of curvature κ at the target's TCPs and the controller's fixed point
    /// stays there, whatever f does where φ* cannot be reached (a target whose three points
    /// are not a rigid hand's). 0 leaves ψ = f − f(φ*).
    pub target_gain: f64,
    /// Which points of φ the target gain pulls.
    pub gain_rows: GainRows,
    /// ψ's anchor is φ* made a rigid hand's ([`rigid_hands`]): the TCP, its approach axis
    /// and its finger axis orthogonalised against it, so that E's zero is a pose the hands
    /// can take.
    pub rigid_anchor: bool,
    /// An anchored ψ's target moves with the scene's points: c ends in [`SCENE_POINTS`]
    /// table-plane points (x, y; the goal, the stick's centre and ends as Ω's geometry head
    /// reads them, and both TCPs at the switch into the phase), and each hand of φ*(c) is
    /// translated in the plane by a combination of them whose weights are a linear head on
    /// c ([`Energy::target`]). A grasp's TCP at t·end 1 + (1 − t)·end 2 lies on the stick's
    /// axis whatever t is; a free linear head on c puts it there only as well as it can
    /// regress the scene's position.
    pub points: bool,
    /// With [`EnergyConfig::points`]: each hand's TCP lies at an affine combination of the
    /// scene's points, P_own + Σ_j β_j(c)·(P_j − P_own) with P_own the hand's TCP at the
    /// switch and β a linear head on c that starts at zero (the hand stays where it is). The
    /// linear head on c gives only the heights and the hand's turn: it cannot place a hand in
    /// the plane by regressing where the scene is.
    pub affine: bool,
    /// c ends in the one-hot of the phase's action ([`ACTIONS`] entries, after the points),
    /// and φ*'s heads read it beside c's first n_c entries: a grasp's target height and a
    /// touch's weight on the goal are then a bias per action, where C's output need not
    /// carry which action the phase is in a form a linear head can read.
    pub action: bool,
    /// With [`EnergyConfig::action`]: the one-hot is of the phase's action and which hand
    /// holds the stick as the phase begins (none, left, right; [`crate::model::phase_symbol`]),
    /// the logical state the skeleton gives. A first grasp's target lies on the stick where
    /// Ω saw it, a handover's beside the hand that holds it; a touch with the stick is the
    /// holder's. One bias per action mixes them.
    pub holder: bool,
    /// The target head's rows of the points' heights (z) get no gradient: they stay where
    /// `train.target_lsq` set them, the mean height per phase symbol at the phases' ends. A
    /// grasp's height is the same in every scene, and Adam's steps on its weights that read
    /// C's output scatter it by centimetres.
    pub hold_heights: bool,
    /// With [`EnergyConfig::points`] and [`EnergyConfig::holder`]: c's stick points are where
    /// the holders have carried the stick by the switch ([`crate::rigid::carried_stick`]), c
    /// holds φ at the switch and the carried ends in 3-D ([`RIGID_WIDTH`] entries after the
    /// points), and a touch with the held stick
    /// takes, for the holding hand, the rigid target of [`crate::rigid::touch_target`] (no
    /// parameters, no gradient) in place of the heads': the planner turns the held stick, and
    /// no affine combination of the scene's points is where that puts the hand.
    pub rigid_touch: bool,
    /// With [`EnergyConfig::rigid_touch`]: a handover's grasping hand takes the rigid target
    /// of [`crate::rigid::handover_target`], on the stick where the holder's target (the
    /// heads') puts it; Ω's points show the stick where it lay before the holder moved it.
    pub rigid_handover: bool,
    /// With [`EnergyConfig::rigid_touch`]: a first grasp's hand is the heads' moved in the
    /// plane onto the stick's axis nearest its TCP at the switch
    /// ([`crate::rigid::first_grasp_target`]).
    pub rigid_grasp: bool,
    /// With [`EnergyConfig::rigid_touch`]: a first grasp's target beyond the arm's reach
    /// slides along the stick to within it ([`crate::rigid::within_reach`]); the slide is
    /// detached and the heads' rows keep their gradient.
    pub rigid_reach: bool,
    /// With [`EnergyConfig::rigid_handover`]: a handover's holder target beyond its arm's
    /// reach moves towards its shoulder ([`crate::rigid::hold_within_reach`], a detached
    /// slide on the heads' rows), and the grasping hand's target slides along the stick to
    /// within its arm's reach ([`crate::rigid::handover_within_reach`]).
    pub rigid_reach_handover: bool,
    /// With [`EnergyConfig::rigid_reach`] and [`EnergyConfig::rigid_reach_handover`]: c
    /// holds the next phase's action ([`NEXT_WIDTH`], before the phase's one-hot), and a
    /// grasp (first or handover) followed by a touch with the stick slides along it until it
    /// leaves the touch the lever it needs ([`crate::rigid::first_grasp_with_lever`],
    /// [`crate::rigid::handover_with_lever`]).
    pub rigid_lever: bool,
    /// With [`EnergyConfig::rigid_reach_handover`]: a handover's grasping hand takes the
    /// stick where the holder holds it now, in φ, rather than where the holder's target will
    /// put it: its rule target is computed with the holder's rows of φ in place of the
    /// holder's target, and enters ψ detached, so that J (of f and of the gain rows) is as
    /// for a target of c alone. ψ's target then depends on φ ([`Energy::target_at`]).
    pub rigid_follow: bool,
    /// With [`EnergyConfig::rigid_lever`]: c also holds the action after the next
    /// ([`NEXT_WIDTH`] more, after the next's), and a first grasp whose next phase hands the
    /// stick over and whose phase after that touches with it keeps the other hand the lever
    /// that touch needs ([`crate::rigid::first_grasp_before_handover`]).
    pub rigid_lever_ahead: bool,
    /// With [`EnergyConfig::rigid_reach_handover`]: a handover's holder keeps the turn of its
    /// hand at the switch and takes only the TCP of its target (kept within reach;
    /// [`crate::rigid::hold_turn`], a detached slide on the heads' rows), and the grasping
    /// hand's rule follows the stick so carried (or, with [`EnergyConfig::rigid_follow`],
    /// where φ's holder has it). The heads' hand shape is a mean over the
    /// training phases, and turning a hand that holds the stick into it can take a wrist
    /// joint to its limit.
    pub rigid_hold_turn: bool,
    /// With [`EnergyConfig::rigid_handover`]: a handover's grasping hand takes its rule
    /// target or the same grasp half a turn about its approach axis, whichever has its x axis
    /// within a quarter turn of the hand's at the switch ([`crate::rigid::nearer_half_turn`]).
    pub rigid_half_turn: bool,
    /// With [`EnergyConfig::rigid_reach_handover`]: how far from its shoulder a handover's
    /// grasping hand may take the stick (m; [`crate::rigid::handover_within_reach`]). A hand
    /// that reaches down to the stick at [`crate::rigid::REACH_M`] stalls short of it.
    pub handover_reach_m: f64,
}

const N_FEATURES: i64 = world::features::N_FEATURES as i64;

/// What c holds for the rigid targets ([`EnergyConfig::rigid_touch`]): φ at the switch, then
/// the carried stick's end 1 and end 2 in 3-D.
pub const RIGID_WIDTH: i64 = N_FEATURES + 6;

/// The action symbols whose one-hot c ends in with [`EnergyConfig::action`].
pub const ACTIONS: i64 = schemas::skeletons::ActionId::COUNT as i64;

/// The one-hot of the next phase's action that c holds with [`EnergyConfig::rigid_lever`]:
/// the action id, or [`ACTIONS`] after the last phase.
pub const NEXT_WIDTH: i64 = ACTIONS + 1;

/// The table-plane points c ends in with [`EnergyConfig::points`]: the goal, the stick's
/// centre, end 1, end 2 (from Ω's geometry head) and the left and right TCPs at the switch.
pub const SCENE_POINTS: i64 = 6;

/// The points of φ whose offsets from φ*'s the target-gain rows hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GainRows {
    /// The two TCPs (6 rows): where the hands go, not how they are turned.
    Tcp,
    /// All three points of both hands (18 rows, all of φ): the hands' poses.
    Hand,
    /// Per hand the TCP (3 rows) and its two directions, approach and finger axis, each a
    /// unit vector from φ's points against the same of φ*'s normalised, times a lever ℓ (m;
    /// 6 rows): the hand's turn weighs as a point ℓ away would, not as the 5 and 10 cm of φ's
    /// points, and a target whose points are not a rigid hand's can still be met in position
    /// and in each direction.
    Pose { lever: f64 },
}

impl GainRows {
    pub fn count(self) -> i64 {
        match self {
            GainRows::Tcp => 6,
            GainRows::Hand | GainRows::Pose { .. } => world::features::N_FEATURES as i64,
        }
    }

    /// The rows' linear map applied to `rows` (B × 18 × …, φ or its tangent; world::features:
    /// nine rows per arm, the TCP, the point back along the approach axis, the point along
    /// the finger axis), B × [`GainRows::count`] × ….
    fn of(self, rows: &Tensor) -> Tensor {
        match self {
            GainRows::Tcp => Tensor::cat(&[rows.narrow(1, 0, 3), rows.narrow(1, 9, 3)], 1),
            GainRows::Hand => rows.shallow_clone(),
            GainRows::Pose { lever } => per_hand(rows, |v, dist| v * (lever / dist)),
        }
    }

    /// What the rows hold the hands to, from the target φ* (B × 18): the same map as
    /// [`GainRows::of`], with the pose rows' directions normalised.
    fn target(self, t: &Tensor) -> Tensor {
        match self {
            GainRows::Tcp | GainRows::Hand => self.of(t),
            GainRows::Pose { lever } => per_hand(t, |v, _| {
                let n = v
                    .square()
                    .sum_dim_intlist(1, true, v.kind())
                    .sqrt()
                    .clamp_min(1e-9);
                v / n * lever
            }),
        }
    }
}

/// The features of the rigid hands nearest φ (B × 18) in the sense of Gram–Schmidt: per hand
/// the TCP stays, the approach axis z is the unit vector from the point back along it to the
/// TCP, the finger axis y the offset of the finger point orthogonalised against z and
/// normalised, and the two points are put back at their distances (world::features::POINTS_TCP).
/// φ*(c) is a free linear head, and its points are rarely a hand's; a hand can take this pose.
pub fn rigid_hands(phi: &Tensor) -> Tensor {
    let p = world::features::POINTS_TCP;
    let (back, side) = (-p[1][2], p[2][1]);
    let unit = |v: &Tensor| {
        v / v
            .square()
            .sum_dim_intlist(1, true, v.kind())
            .sqrt()
            .clamp_min(1e-9)
    };
    let mut parts = Vec::with_capacity(6);
    for arm in 0..2 {
        let tcp = phi.narrow(1, 9 * arm, 3);
        let z = unit(&(&tcp - phi.narrow(1, 9 * arm + 3, 3)));
        let yv = phi.narrow(1, 9 * arm + 6, 3) - &tcp;
        let y = unit(&(&yv - &z * (&yv * &z).sum_dim_intlist(1, true, yv.kind())));
        let (approach, finger) = (&tcp - &z * back, &tcp + &y * side);
        parts.extend([tcp, approach, finger]);
    }
    Tensor::cat(&parts, 1)
}

/// Per hand of `rows` (B × 18 × …): its TCP rows, then `dir` of the offsets of its two other
/// points from the TCP (back along the approach axis, along the finger axis), each with that
/// point's distance from the TCP (m, world::features::POINTS_TCP).
fn per_hand(rows: &Tensor, dir: impl Fn(Tensor, f64) -> Tensor) -> Tensor {
    let p = world::features::POINTS_TCP;
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let mut parts = Vec::with_capacity(6);
    for arm in 0..2 {
        let tcp = rows.narrow(1, 9 * arm, 3);
        parts.push(tcp.shallow_clone());
        for k in 1..3 {
            parts.push(dir(
                rows.narrow(1, 9 * arm + 3 * k, 3) - &tcp,
                norm(p[k as usize]),
            ));
        }
    }
    Tensor::cat(&parts, 1)
}

impl Default for EnergyConfig {
    fn default() -> Self {
        Self {
            n_phi: world::features::N_FEATURES as i64,
            n_c: 64,
            hidden: 256,
            layers: 2,
            n_e: 32,
            anchored: false,
            detach_target: false,
            target_gain: 0.0,
            rigid_anchor: false,
            gain_rows: GainRows::Tcp,
            points: false,
            affine: false,
            action: false,
            holder: false,
            hold_heights: false,
            rigid_touch: false,
            rigid_handover: false,
            rigid_grasp: false,
            rigid_reach: false,
            rigid_reach_handover: false,
            rigid_lever: false,
            rigid_follow: false,
            rigid_lever_ahead: false,
            rigid_hold_turn: false,
            rigid_half_turn: false,
            handover_reach_m: crate::rigid::REACH_M,
        }
    }
}

impl EnergyConfig {
    /// The width of c as ψ reads it: n_c, the scene's points with [`EnergyConfig::points`],
    /// φ at the switch with [`EnergyConfig::rigid_touch`], the next phase's action with
    /// [`EnergyConfig::rigid_lever`], the action's one-hot with [`EnergyConfig::action`].
    pub fn c_width(&self) -> i64 {
        self.n_c
            + if self.points { 2 * SCENE_POINTS } else { 0 }
            + if self.rigid_touch { RIGID_WIDTH } else { 0 }
            + self.next_blocks() * NEXT_WIDTH
            + self.phase_symbols()
    }

    /// How many of the next phases' actions c holds ([`NEXT_WIDTH`] each, before the phase's
    /// one-hot): the next with [`EnergyConfig::rigid_lever`], and the one after it with
    /// [`EnergyConfig::rigid_lever_ahead`].
    pub fn next_blocks(&self) -> i64 {
        i64::from(self.rigid_lever) + i64::from(self.rigid_lever && self.rigid_lever_ahead)
    }

    /// The width of the phase's one-hot that c ends in: [`ACTIONS`] with
    /// [`EnergyConfig::action`], three times that with [`EnergyConfig::holder`], else 0.
    pub fn phase_symbols(&self) -> i64 {
        match (self.action, self.holder) {
            (false, _) => 0,
            (true, false) => ACTIONS,
            (true, true) => 3 * ACTIONS,
        }
    }

    /// The width of what φ*'s heads read: n_c, and the phase's one-hot.
    fn head_width(&self) -> i64 {
        self.n_c + self.phase_symbols()
    }
}

/// ψ: `layers` softplus layers then a linear output. Its parameters are named as PyTorch's
/// `nn.Sequential(Linear, Softplus, …, Linear)` under the path it is built on
/// (`<path>.0.weight`, `<path>.2.weight`, …), so that a checkpoint loads into that module.
#[derive(Debug)]
pub struct Energy {
    hidden: Vec<nn::Linear>,
    out: nn::Linear,
    /// φ*(c) of an anchored ψ.
    pub(crate) target: Option<nn::Linear>,
    /// Per hand the weights of the scene's points in its translation ([`EnergyConfig::points`]).
    pub(crate) point_weights: Option<nn::Linear>,
    pub(crate) cfg: EnergyConfig,
}

impl Energy {
    pub fn new(p: &nn::Path, cfg: EnergyConfig) -> Self {
        let mut width = cfg.n_phi + cfg.c_width();
        let hidden = (0..cfg.layers)
            .map(|k| {
                let l = nn::linear(p / (2 * k), width, cfg.hidden, crate::init::linear(width));
                width = cfg.hidden;
                l
            })
            .collect();
        let out = nn::linear(
            p / (2 * cfg.layers),
            width,
            cfg.n_e,
            crate::init::linear(width),
        );
        let target = cfg.anchored.then(|| {
            nn::linear(
                p / "target",
                cfg.head_width(),
                cfg.n_phi,
                crate::init::linear(cfg.head_width()),
            )
        });
        // Zero at the start, so that φ* begins as the plain linear head's (or, affine, with
        // each hand at its own TCP at the switch). The affine weights have their own name, so
        // that a checkpoint says which target it holds.
        let point_weights = (cfg.anchored && cfg.points).then(|| {
            nn::linear(
                p / if cfg.affine { "affine" } else { "points" },
                cfg.head_width(),
                2 * SCENE_POINTS,
                nn::LinearConfig {
                    ws_init: nn::Init::Const(0.0),
                    bs_init: Some(nn::Init::Const(0.0)),
                    bias: true,
                },
            )
        });
        Self {
            hidden,
            out,
            target,
            point_weights,
            cfg,
        }
    }

    /// φ*(c) of an anchored ψ (B × n_φ): a linear head on c's first n_c entries, and with
    /// [`EnergyConfig::points`] each hand's three points translated in the table plane by
    /// Σ_j α_j(c)·P_j over the scene's points P_j that c ends in (α a linear head on c), or
    /// with [`EnergyConfig::affine`] translated so that its TCP is at
    /// P_own + Σ_j β_j(c)·(P_j − P_own).
    pub fn target(&self, c: &Tensor) -> Option<Tensor> {
        self.target_with(None, c)
    }

    /// [`Energy::target`] at `phi` (B × n_φ): with [`EnergyConfig::rigid_follow`] a
    /// handover's grasping hand follows the holder's rows of `phi`; the same as
    /// [`Energy::target`] without it.
    pub fn target_at(&self, phi: &Tensor, c: &Tensor) -> Option<Tensor> {
        self.target_with(Some(phi), c)
    }

    fn target_with(&self, phi: Option<&Tensor>, c: &Tensor) -> Option<Tensor> {
        let head = self.target.as_ref()?;
        let base = self.base_target(head, &self.head_input(c));
        let (Some(alpha), Some(points)) = (self.point_weights(c), self.scene_points(c)) else {
            return Some(base);
        };
        let t = self.point_target(c, base, &alpha, &points);
        Some(
            if self.cfg.rigid_touch
                || self.cfg.rigid_handover
                || self.cfg.rigid_grasp
                || self.cfg.rigid_reach
            {
                self.with_rigid_targets(c, t, phi.filter(|_| self.cfg.rigid_follow))
            } else {
                t
            },
        )
    }

    /// The heads' target `base` with each hand moved in the plane by the point weights.
    fn point_target(&self, c: &Tensor, base: Tensor, alpha: &Tensor, points: &Tensor) -> Tensor {
        let b = c.size()[0];
        // B × 2 (hands) × 2 (x, y), then z = 0 and the same shift for the hand's three points.
        let shift = if self.cfg.affine {
            // The hands' own TCPs are the last two points; the shift takes the head's TCP
            // (x, y) to the combination, so none of the head's plane position remains.
            let own = points.narrow(1, SCENE_POINTS - 2, 2);
            let diffs = points.unsqueeze(1) - own.unsqueeze(2);
            let tcp = &own + (alpha.unsqueeze(-1) * diffs).sum_dim_intlist(2, false, c.kind());
            let head_tcp = base.reshape([b, 2, 9]).narrow(2, 0, 2);
            tcp - head_tcp
        } else {
            alpha.matmul(points)
        };
        let shift = Tensor::cat(
            &[shift, Tensor::zeros([b, 2, 1], (c.kind(), c.device()))],
            2,
        );
        let shift = shift
            .unsqueeze(2)
            .expand([b, 2, 3, 3], false)
            .reshape([b, self.cfg.n_phi]);
        base + shift
    }

    /// `t` (B × n_φ) with the rigid targets of [`EnergyConfig::rigid_touch`] (the holding
    /// hand's rows of a touch with the held stick, [`crate::rigid::touch_target`]), of
    /// [`EnergyConfig::rigid_handover`] (the grasping hand's rows of a handover,
    /// [`crate::rigid::handover_target`] from the holder's rows of `t`) and of
    /// [`EnergyConfig::rigid_grasp`] (a first grasp's, [`crate::rigid::first_grasp_target`]
    /// from its rows of `t`), from c's points, φ at the switch and phase symbol; those rows
    /// get no gradient. With [`EnergyConfig::rigid_reach`] a first grasp's rows (the heads'
    /// or `rigid_grasp`'s) are then kept within reach ([`crate::rigid::within_reach`]) by a
    /// detached slide, through which the heads' rows keep their gradient; with
    /// [`EnergyConfig::rigid_reach_handover`] so are a handover's holder's (and its grasping
    /// hand's rule follows the holder's target so kept), with
    /// [`EnergyConfig::rigid_hold_turn`] turned as the holder's hand is at the switch; with
    /// `now` (φ, B × n_φ; [`EnergyConfig::rigid_follow`]) a handover's grasping hand's rule
    /// takes the holder's rows of `now` in place of its target.
    fn with_rigid_targets(&self, c: &Tensor, t: Tensor, now: Option<&Tensor>) -> Tensor {
        use schemas::skeletons::ActionId;
        /// What a row's rigid rows are: (row, hand whose rows they are, what they are).
        enum Rigid {
            /// The holder touches the goal with end `0` (0: end 1, 1: end 2).
            Touch(usize),
            /// The hand takes the stick from the other.
            Handover,
            /// The hand takes the stick from the table.
            FirstGrasp,
        }
        let b = c.size()[0];
        let first_grasp = self.cfg.rigid_grasp || self.cfg.rigid_reach;
        let w = self.cfg.phase_symbols();
        let symbols = Vec::<i64>::try_from(
            c.narrow(1, self.cfg.c_width() - w, w)
                .argmax(1, false)
                .to_device(tch::Device::Cpu),
        )
        .expect("an i64 tensor");
        // The next phases' actions c holds (`rigid_lever`): block i is phase k + 1 + i's.
        let blocks = self.cfg.next_blocks();
        let ahead: Vec<Vec<Option<ActionId>>> = (0..blocks)
            .map(|i| {
                let at = self.cfg.c_width() - w - NEXT_WIDTH * (blocks - i);
                Vec::<i64>::try_from(
                    c.narrow(1, at, NEXT_WIDTH)
                        .argmax(1, false)
                        .to_device(tch::Device::Cpu),
                )
                .expect("an i64 tensor")
                .into_iter()
                .map(|a| ActionId::from_id(a as u32))
                .collect()
            })
            .collect();
        let touch_end = |a: Option<ActionId>| match a {
            Some(ActionId::TouchStickEnd1) => Some(0),
            Some(ActionId::TouchStickEnd2) => Some(1),
            _ => None,
        };
        // The next phase's touch with the stick, by end (0: end 1, 1: end 2).
        let next_touch: Vec<Option<usize>> = match ahead.first() {
            Some(next) => next.iter().map(|&a| touch_end(a)).collect(),
            None => vec![None; b as usize],
        };
        // A handover next and then a touch (`rigid_lever_ahead`): the hand that will take the
        // stick, and the touch's end.
        let handover_then_touch: Vec<Option<(usize, usize)>> = match ahead.as_slice() {
            [next, after] => next
                .iter()
                .zip(after)
                .map(|(&n, &a)| {
                    let taker = match n {
                        Some(ActionId::GraspL) => 0,
                        Some(ActionId::GraspR) => 1,
                        _ => return None,
                    };
                    touch_end(a).map(|e| (taker, e))
                })
                .collect(),
            _ => vec![None; b as usize],
        };
        let rigid: Vec<(usize, usize, Rigid)> = symbols
            .iter()
            .enumerate()
            .filter_map(|(row, &s)| {
                let holder = match s / ACTIONS {
                    0 => {
                        return match ActionId::from_id(s as u32)? {
                            ActionId::GraspL if first_grasp => Some((row, 0, Rigid::FirstGrasp)),
                            ActionId::GraspR if first_grasp => Some((row, 1, Rigid::FirstGrasp)),
                            _ => None,
                        };
                    }
                    h => h as usize - 1,
                };
                match ActionId::from_id((s % ACTIONS) as u32)? {
                    ActionId::TouchStickEnd1 if self.cfg.rigid_touch => {
                        Some((row, holder, Rigid::Touch(0)))
                    }
                    ActionId::TouchStickEnd2 if self.cfg.rigid_touch => {
                        Some((row, holder, Rigid::Touch(1)))
                    }
                    ActionId::GraspL if self.cfg.rigid_handover && holder == 1 => {
                        Some((row, 0, Rigid::Handover))
                    }
                    ActionId::GraspR if self.cfg.rigid_handover && holder == 0 => {
                        Some((row, 1, Rigid::Handover))
                    }
                    _ => None,
                }
            })
            .collect();
        if rigid.is_empty() {
            return t;
        }
        // A batch's rows are its phases' c repeated once per transition: each distinct row is
        // solved once.
        let width = self.cfg.c_width() as usize;
        let rows = crate::to_f64(c);
        let heads = crate::to_f64(&t);
        let now = now.map(crate::to_f64);
        let n = N_FEATURES as usize;
        let mut values = vec![0.0; b as usize * n];
        let mut mask = vec![0.0; b as usize * n];
        // The detached slides of `rigid_reach` on the heads' rows.
        let mut slide = vec![0.0; b as usize * n];
        let mut solved: std::collections::HashMap<Vec<u64>, [f64; 9]> =
            std::collections::HashMap::new();
        for (row, hand, what) in rigid {
            let at = row * n + 9 * hand;
            let here = &rows[row * width..][..width];
            // Where the grasp follows the holder, its target depends on φ's row too.
            let holder_now = match (&what, &now) {
                (Rigid::Handover, Some(now)) => {
                    Some(&now[row * n + 9 * (1 - hand)..row * n + 9 * (1 - hand) + 9])
                }
                _ => None,
            };
            let key: Vec<u64> = here
                .iter()
                .chain(holder_now.into_iter().flatten())
                .map(|v| v.to_bits())
                .collect();
            let points = &here[self.cfg.n_c as usize..];
            let block = &points[2 * SCENE_POINTS as usize..];
            let switch = |arm: usize| &block[9 * arm..9 * arm + 9];
            let ends: crate::rigid::StickEnds =
                std::array::from_fn(|e| std::array::from_fn(|i| block[n + 3 * e + i]));
            // A handover's holder: its heads' rows, and where `rigid_reach_handover` keeps them.
            let holder_at = row * n + 9 * (1 - hand);
            let holder = &heads[holder_at..holder_at + 9];
            let hold =
                (matches!(what, Rigid::Handover) && self.cfg.rigid_reach_handover).then(|| {
                    let kept = crate::rigid::hold_within_reach(holder, 1 - hand);
                    if self.cfg.rigid_hold_turn {
                        crate::rigid::hold_turn(&kept, switch(1 - hand))
                    } else {
                        kept
                    }
                });
            let goal = [points[0], points[1], world::scene::GOAL_HEIGHT_M];
            let lever = next_touch[row];
            let target = *solved.entry(key).or_insert_with(|| match what {
                Rigid::Touch(end) => crate::rigid::touch_target(
                    switch(hand),
                    hand,
                    ends[end],
                    goal,
                    crate::rigid::TOUCH_TURN_LEVER_M,
                ),
                Rigid::FirstGrasp => {
                    let own = switch(hand);
                    let target = if self.cfg.rigid_grasp {
                        crate::rigid::first_grasp_target(
                            &heads[at..at + 9],
                            [own[0], own[1], own[2]],
                            ends,
                        )
                    } else {
                        std::array::from_fn(|i| heads[at + i])
                    };
                    let target = if self.cfg.rigid_reach {
                        crate::rigid::within_reach(&target, hand, ends)
                    } else {
                        target
                    };
                    match (lever, handover_then_touch[row]) {
                        (Some(end), _) => {
                            crate::rigid::first_grasp_with_lever(&target, hand, ends, end, goal)
                        }
                        (None, Some((taker, end))) if taker != hand => {
                            crate::rigid::first_grasp_before_handover(
                                &target, hand, ends, end, goal,
                            )
                        }
                        _ => target,
                    }
                }
                Rigid::Handover => match (hold.as_ref().map(|h| holder_now.unwrap_or(h)), lever) {
                    (Some(hold), Some(end)) => crate::rigid::handover_with_lever(
                        switch(1 - hand),
                        hold,
                        ends,
                        hand,
                        end,
                        goal,
                        self.cfg.handover_reach_m,
                    ),
                    (Some(hold), None) => crate::rigid::handover_within_reach(
                        switch(1 - hand),
                        hold,
                        ends,
                        hand,
                        self.cfg.handover_reach_m,
                    ),
                    (None, _) => crate::rigid::handover_target(switch(1 - hand), holder, ends),
                },
            });
            let target = if matches!(what, Rigid::Handover) && self.cfg.rigid_half_turn {
                crate::rigid::nearer_half_turn(target, switch(hand))
            } else {
                target
            };
            if let Some(hold) = hold {
                for i in 0..9 {
                    slide[holder_at + i] = hold[i] - heads[holder_at + i];
                }
            }
            if matches!(what, Rigid::FirstGrasp) && !self.cfg.rigid_grasp {
                for i in 0..9 {
                    slide[at + i] = target[i] - heads[at + i];
                }
            } else {
                values[at..at + 9].copy_from_slice(&target);
                mask[at..at + 9].fill(1.0);
            }
        }
        let tensor = |v: Vec<f64>| {
            Tensor::from_slice(&v)
                .reshape([b, N_FEATURES])
                .to_kind(t.kind())
                .to_device(t.device())
        };
        let mask = tensor(mask);
        &t * (1.0 - &mask) + tensor(values) * mask + tensor(slide)
    }

    /// The target head on its input; with [`EnergyConfig::hold_heights`] its height rows
    /// detached, so that the value is the head's and only the other rows get a gradient.
    fn base_target(&self, head: &nn::Linear, input: &Tensor) -> Tensor {
        if !self.cfg.hold_heights {
            return input.apply(head);
        }
        let rows = world::features::N_FEATURES as i64;
        let z: Vec<f64> = (0..rows)
            .map(|i| if i % 3 == 2 { 1.0 } else { 0.0 })
            .collect();
        let z = Tensor::from_slice(&z)
            .to_kind(head.ws.kind())
            .to_device(head.ws.device());
        let held = |t: &Tensor, m: &Tensor| t * (1.0 - m) + t.detach() * m;
        let w = held(&head.ws, &z.unsqueeze(1));
        let b = head.bs.as_ref().map(|b| held(b, &z));
        input.linear(&w, b.as_ref())
    }

    /// What φ*'s heads read of c (B × n_c, and the action's one-hot after it with
    /// [`EnergyConfig::action`]).
    pub(crate) fn head_input(&self, c: &Tensor) -> Tensor {
        if self.cfg.action {
            let w = self.cfg.phase_symbols();
            let at = self.cfg.c_width() - w;
            Tensor::cat(&[c.narrow(1, 0, self.cfg.n_c), c.narrow(1, at, w)], 1)
        } else {
            c.narrow(1, 0, self.cfg.n_c)
        }
    }

    /// Per hand the weights of the scene's points in φ*'s translation (B × 2 ×
    /// [`SCENE_POINTS`]: α, or β with [`EnergyConfig::affine`]); None without
    /// [`EnergyConfig::points`].
    pub fn point_weights(&self, c: &Tensor) -> Option<Tensor> {
        let w = self.point_weights.as_ref()?;
        let b = c.size()[0];
        Some(self.head_input(c).apply(w).reshape([b, 2, SCENE_POINTS]))
    }

    /// The affine point weights' parameters, for holding them after their fit
    /// (`train.target_hold`).
    pub fn point_weight_params(&self) -> Vec<Tensor> {
        crate::init::linear_params(self.point_weights.as_ref())
    }

    /// The table-plane points c ends in (B × [`SCENE_POINTS`] × 2) with
    /// [`EnergyConfig::points`].
    pub fn scene_points(&self, c: &Tensor) -> Option<Tensor> {
        self.cfg.points.then(|| {
            c.narrow(1, self.cfg.n_c, 2 * SCENE_POINTS)
                .reshape([c.size()[0], SCENE_POINTS, 2])
        })
    }

    /// f(φ, c): the MLP itself.
    fn mlp(&self, phi: &Tensor, c: &Tensor) -> Tensor {
        let mut h = Tensor::cat(&[phi, c], 1);
        for l in &self.hidden {
            h = h.apply(l).softplus();
        }
        h.apply(&self.out)
    }

    /// φ*(c) as ψ sees it: detached when only the target loss trains it, and a rigid hand's
    /// with [`EnergyConfig::rigid_anchor`].
    fn anchor(&self, phi: &Tensor, c: &Tensor) -> Option<Tensor> {
        self.target_at(phi, c).map(|t| {
            let t = if self.cfg.detach_target {
                t.detach()
            } else {
                t
            };
            if self.cfg.rigid_anchor {
                rigid_hands(&t)
            } else {
                t
            }
        })
    }

    /// ψ from f(φ, c) and the anchor φ*: f − f(φ*, c), then the target-gain rows
    /// √κ·(x(φ) − x(φ*)) when κ > 0; f itself when not anchored.
    fn anchored(&self, f: Tensor, phi: &Tensor, c: &Tensor) -> Tensor {
        let Some(t) = self.anchor(phi, c) else {
            return f;
        };
        let psi = f - self.mlp(&t, c);
        if self.has_gain_rows() {
            let rows = self.cfg.gain_rows;
            let pull = (rows.of(phi) - rows.target(&t)) * self.cfg.target_gain.sqrt();
            Tensor::cat(&[psi, pull], 1)
        } else {
            psi
        }
    }

    pub fn config(&self) -> EnergyConfig {
        self.cfg
    }

    /// Whether ψ ends in the target gain's rows: anchored, with κ > 0.
    fn has_gain_rows(&self) -> bool {
        self.target.is_some() && self.cfg.target_gain > 0.0
    }

    /// ψ's output size: n_E, plus the target-gain rows when κ > 0.
    pub fn outputs(&self) -> i64 {
        self.cfg.n_e
            + if self.has_gain_rows() {
                self.cfg.gain_rows.count()
            } else {
                0
            }
    }

    /// ψ for a batch: `phi` (B × n_φ) and `c` (B × n_c) → B × [`Energy::outputs`].
    pub fn forward(&self, phi: &Tensor, c: &Tensor) -> Tensor {
        self.anchored(self.mlp(phi, c), phi, c)
    }

    /// ψ and its Jacobian along `tangent` (B × n_φ × m) for a batch: (∂ψ/∂φ)·tangent,
    /// B × [`Energy::outputs`] × m, in closed form, the tangent pushed through the layers forwards:
    /// W_out · diag(σ(a_L)) · W_L ⋯ diag(σ(a_1)) · W_1[:, :n_φ] · tangent, σ = softplus′.
    /// With tangent = ∂φ/∂q it is J = ∂ψ/∂q (m = 14 columns through the layers, not 18).
    /// The columns are carried transposed (B × m × width), so that each layer is one matrix
    /// product of all B·m rows with Wᵀ and the σ factor a broadcast over contiguous rows; J
    /// comes back as a transposed view of that.
    pub fn forward_with_jacobian(
        &self,
        phi: &Tensor,
        c: &Tensor,
        tangent: &Tensor,
    ) -> (Tensor, Tensor) {
        let n_phi = self.cfg.n_phi;
        let mut h = Tensor::cat(&[phi, c], 1);
        let mut jac_t = tangent.transpose(1, 2);
        let mut first = true;
        for l in &self.hidden {
            let a = h.apply(l);
            let w = if first {
                jac_t.matmul(&l.ws.narrow(1, 0, n_phi).tr())
            } else {
                jac_t.matmul(&l.ws.tr())
            };
            first = false;
            jac_t = a.sigmoid().unsqueeze(1) * w;
            h = a.softplus();
        }
        let psi = self.anchored(h.apply(&self.out), phi, c);
        let j_t = if first {
            jac_t.matmul(&self.out.ws.narrow(1, 0, n_phi).tr())
        } else {
            jac_t.matmul(&self.out.ws.tr())
        };
        let j = j_t.transpose(1, 2);
        if self.has_gain_rows() {
            // The target-gain rows' Jacobian: √κ times the tangent's rows of those points.
            let pull = self.cfg.gain_rows.of(tangent) * self.cfg.target_gain.sqrt();
            (psi, Tensor::cat(&[j, pull], 1))
        } else {
            (psi, j)
        }
    }
}

/// E_c(q) = ½‖ψ‖² per batch row (B).
pub fn energy(psi: &Tensor) -> Tensor {
    psi.square().sum_dim_intlist(-1, false, psi.kind()) * 0.5
}

/// Paper eq. 4 for a batch: Δq = −(R + JᵀJ)⁻¹ Jᵀψ with J = ∂ψ/∂q and R = r·I. `psi`
/// B × n (ψ's outputs), `j` B × n × n_q → B × n_q. The solve is a batched Cholesky (R + JᵀJ is positive
/// definite for r > 0), differentiable in ψ and J.
pub fn policy(psi: &Tensor, j: &Tensor, r: f64) -> Tensor {
    let jt = j.transpose(1, 2);
    let n_q = j.size()[2];
    let eye = Tensor::eye(n_q, (psi.kind(), psi.device()));
    let m = jt.matmul(j) + eye * r;
    let rhs = -jt.matmul(&psi.unsqueeze(-1));
    let l = m.linalg_cholesky(false);
    rhs.cholesky_solve(&l, false).squeeze_dim(-1)
}

/// Which way a joint sits at one of its limits for [`policy_within`]: +1 at its upper limit,
/// −1 at its lower, 0 between them.
pub type AtLimit = i8;

/// Eq. 4's step with the joints at their limits kept there where the step would take them
/// beyond: Δq minimises ½ΔqᵀRΔq + ½‖ψ + JΔq‖² subject to Δq_j ≤ 0 for a joint at its upper
/// limit and Δq_j ≥ 0 at its lower (`at_limit`, B × n_q). A primal active set: a joint the
/// free step pushes out joins it (its column of J left out, so its Δq_j is 0), a joint whose
/// multiplier says the quadratic would fall by moving it inwards leaves it, until neither
/// happens (at most 2·n_q solves; one where no joint is at a limit). No gradients: for
/// inference.
pub fn policy_within(psi: &Tensor, j: &Tensor, r: f64, at_limit: &[Vec<AtLimit>]) -> Tensor {
    let (b, n_q) = (j.size()[0] as usize, j.size()[2] as usize);
    let mut active = vec![vec![false; n_q]; b];
    let mut dq = policy(psi, j, r);
    if at_limit.iter().all(|row| row.iter().all(|&s| s == 0)) {
        return dq;
    }
    let jt = j.transpose(1, 2);
    for _ in 0..2 * n_q {
        let step = crate::to_f64(&dq);
        // ∂/∂Δq of the quadratic at the step: RΔq + Jᵀ(ψ + JΔq).
        let grad = &dq * r
            + jt.matmul(&(j.matmul(&dq.unsqueeze(-1)) + psi.unsqueeze(-1)))
                .squeeze_dim(-1);
        let grad = crate::to_f64(&grad);
        let mut added = false;
        for (i, row) in at_limit.iter().enumerate() {
            for (k, &side) in row.iter().enumerate() {
                let d = step[i * n_q + k];
                if side != 0 && !active[i][k] && f64::from(side) * d > 0.0 {
                    active[i][k] = true;
                    added = true;
                }
            }
        }
        let mut released = false;
        if !added {
            for (i, row) in at_limit.iter().enumerate() {
                for (k, &side) in row.iter().enumerate() {
                    // Moving inwards (−side) lowers the quadratic where side·g > 0.
                    if active[i][k] && f64::from(side) * grad[i * n_q + k] > 0.0 {
                        active[i][k] = false;
                        released = true;
                    }
                }
            }
        }
        if !added && !released {
            break;
        }
        let keep: Vec<f64> = active
            .iter()
            .flat_map(|row| row.iter().map(|&a| if a { 0.0 } else { 1.0 }))
            .collect();
        let keep = Tensor::from_slice(&keep)
            .reshape([b as i64, 1, n_q as i64])
            .to_kind(j.kind())
            .to_device(j.device());
        dq = policy(psi, &(j * keep), r);
    }
    dq
}

/// φ(q) and ∂φ/∂q row-major: ∂φ_i/∂q_j at i·14 + j (nalgebra stores column-major).
pub fn features_row_major(
    q: &[f64; world::DOF],
) -> (
    [f64; world::features::N_FEATURES],
    [f64; world::features::N_FEATURES * world::DOF],
) {
    let (f, j) = world::features::phi(&world::kinematics::fk(q));
    let dof = world::DOF;
    (
        std::array::from_fn(|i| f[i]),
        std::array::from_fn(|k| j[(k / dof, k % dof)]),
    )
}

/// φ(q) and ∂φ/∂q of a batch of configurations as tensors of `kind` (B × 18, B × 18 × 14).
pub fn features(qs: &[[f64; world::DOF]], kind: Kind) -> (Tensor, Tensor) {
    let n = world::features::N_FEATURES;
    let mut phi: Vec<f64> = Vec::with_capacity(qs.len() * n);
    let mut jac: Vec<f64> = Vec::with_capacity(qs.len() * n * world::DOF);
    for q in qs {
        let (f, j) = features_row_major(q);
        phi.extend(f);
        jac.extend(j);
    }
    let b = qs.len() as i64;
    (
        Tensor::from_slice(&phi)
            .reshape([b, n as i64])
            .to_kind(kind),
        Tensor::from_slice(&jac)
            .reshape([b, n as i64, world::DOF as i64])
            .to_kind(kind),
    )
}
