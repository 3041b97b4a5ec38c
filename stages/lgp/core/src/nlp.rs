//! The nonlinear program of one scene and one skeleton (DESIGN.md §6, paper eq. 1).
//!
//! The path has K phases of T steps; step t = 1..=KT has the state x_t = (q_t ∈ R^14, s_t),
//! where s_t is the grasp parameter of the stick's attachment (the holding TCP's signed
//! position along the stick from its centre). x_0 = (q_home, 0) is fixed. The stick's roll
//! about its own axis is not a variable: the stick is a capsule, symmetric about its axis, so
//! no cost or constraint depends on it (it would be a direction of zero curvature).
//!
//! Which s places the stick at step t: the stick's mode at step t is that of its phase (the
//! symbolic state before the phase's action), with attachment parameter s_{t−1}. Within a mode
//! s_t = s_{t−1} (continuity, an equality); at the end step of a grasp phase s_t is free — it
//! is the new grasp, tied to the stick by the grasp constraints — and the next phase's stick
//! hangs from the new gripper at s_t. So every term below is a function of (x_{t−1}, x_t)
//! only, and the stick never jumps at a switch (the grasp constraints put the new gripper
//! where the stick is).
//!
//! Every step has: the control cost w_t‖q_t − q_{t−1}‖² (w_t = control weight, times the rest
//! weight at a phase's last step, which makes coming to rest at a phase end a cost), a small
//! homing cost w_h‖q_t − q_home‖², joint limits and collision distances (inequalities,
//! ≤ 0 form), attachment continuity (equality). A phase's last step adds its action's terms
//! from [`crate::terms`].

use nalgebra::{SMatrix, SVector};
use world::collision::{Body, CollisionWorld};
use world::kinematics::{Arm, DOF, RobotState, fk, q_home, q_limits};
use world::scene::{Scene, StickPose};

use crate::logic::Geometric;
use crate::rows::{GRASP_EQ, GRASP_INEQ, RowId, TOUCH_EQ};
use crate::terms;

/// Variables per step: q (14) and the grasp parameter s.
pub const NX: usize = 15;
/// Index of s in a step's state.
pub const S: usize = 14;
pub type State = SVector<f64, NX>;
/// A gradient with respect to (x_{t−1}, x_t).
pub type Grad2 = SVector<f64, { 2 * NX }>;

/// The step cost f_t(x_{t−1}, x_t) = w_t‖q_t − q_{t−1}‖² + w_h‖q_t − q_home‖² (w_t the
/// control weight, times the rest weight at a phase's last step; s carries no cost) with its
/// gradient and Hessian: the one definition that the solver's merit, the Lagrangian gradient,
/// KODP, the one-step MPC and the transitions writer use. f is quadratic, so the Hessian is
/// exact and constant: [[2w_t I, −2w_t I], [−2w_t I, 2(w_t + w_h) I]] on the q parts.
#[derive(Debug, Clone, Copy)]
pub struct StepCost {
    pub value: f64,
    /// ∇f with respect to (x_{t−1}, x_t).
    pub grad: Grad2,
    pub velocity_weight: f64,
    pub home_weight: f64,
}

impl StepCost {
    /// ∂²f/∂q_{t−1}² = this · I.
    pub fn hess_prev(&self) -> f64 {
        2.0 * self.velocity_weight
    }
    /// ∂²f/∂q_t² = this · I.
    pub fn hess_cur(&self) -> f64 {
        2.0 * (self.velocity_weight + self.home_weight)
    }
    /// ∂²f/∂q_t∂q_{t−1} = this · I.
    pub fn hess_cross(&self) -> f64 {
        -2.0 * self.velocity_weight
    }
    /// ∇f with respect to x_t alone.
    pub fn grad_cur(&self) -> State {
        self.grad.fixed_rows::<NX>(NX).into_owned()
    }
    /// The whole Hessian with respect to (x_{t−1}, x_t).
    pub fn hessian(&self) -> SMatrix<f64, { 2 * NX }, { 2 * NX }> {
        let mut h = SMatrix::<f64, { 2 * NX }, { 2 * NX }>::zeros();
        for j in 0..DOF {
            h[(j, j)] = self.hess_prev();
            h[(NX + j, NX + j)] = self.hess_cur();
            h[(j, NX + j)] = self.hess_cross();
            h[(NX + j, j)] = self.hess_cross();
        }
        h
    }
}

/// What happens at the end of a phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseEnd {
    Touch(Arm),
    /// `from`: the arm that holds the stick until this step (a handover), if any.
    Grasp {
        arm: Arm,
        from: Option<Arm>,
    },
    TouchStick {
        end1: bool,
    },
}

/// A phase: who holds the stick during it, and its final action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Phase {
    pub holder: Option<Arm>,
    pub end: PhaseEnd,
}

fn arm_of(left: bool) -> Arm {
    if left { Arm::Left } else { Arm::Right }
}

/// The phases of a skeleton, given its actions' geometric meaning.
pub fn phases(actions: &[Geometric]) -> Result<Vec<Phase>, String> {
    let mut holder = None;
    let mut out = Vec::with_capacity(actions.len());
    for (k, a) in actions.iter().enumerate() {
        let end = match *a {
            Geometric::Touch { left } => PhaseEnd::Touch(arm_of(left)),
            Geometric::Grasp { left } => PhaseEnd::Grasp {
                arm: arm_of(left),
                from: holder,
            },
            Geometric::TouchStick { end1 } => {
                if holder.is_none() {
                    return Err(format!(
                        "action {k} touches with the stick, but no arm holds it"
                    ));
                }
                PhaseEnd::TouchStick { end1 }
            }
        };
        out.push(Phase { holder, end });
        if let PhaseEnd::Grasp { arm, from } = end {
            if from == Some(arm) {
                return Err(format!(
                    "action {k}: the arm grasps the stick it already holds"
                ));
            }
            holder = Some(arm);
        }
    }
    Ok(out)
}

/// The program's weights and margins (the `lgp` stage's config).
#[derive(Debug, Clone, PartialEq)]
pub struct NlpConfig {
    pub steps_per_phase: usize,
    pub control_weight: f64,
    pub rest_weight: f64,
    pub home_weight: f64,
    /// Required clearance of every collision pair except the held stick and the table.
    pub collision_margin_m: f64,
    /// Pairs farther apart than this are not constraints at this step.
    pub cull_m: f64,
    /// A grasp keeps this far from the stick's ends.
    pub grasp_margin_m: f64,
    /// Interior points per step whose collisions are constraints too, at most; a step uses as
    /// many as its motion needs (see SUBSTEP_SPACING_M).
    pub collision_substeps: usize,
}

impl Default for NlpConfig {
    fn default() -> Self {
        Self {
            steps_per_phase: 20,
            control_weight: 1.0,
            rest_weight: 10.0,
            home_weight: 1e-3,
            collision_margin_m: 0.005,
            cull_m: 0.05,
            grasp_margin_m: 0.03,
            collision_substeps: 7,
        }
    }
}

/// One constraint row: what it constrains (stable across iterations, for its multiplier),
/// value and gradient with respect to (x_{t−1}, x_t). `prev` is false when the x_{t−1} half is
/// zero.
#[derive(Debug, Clone)]
pub struct Row {
    pub id: RowId,
    pub value: f64,
    pub grad: Grad2,
    pub prev: bool,
}

/// The continuity row is (s_t − s_{t−1}) in units of 1/CONTINUITY_SCALE m, so that the
/// equality tolerance allows a slip of eq_tol/CONTINUITY_SCALE per step (10 µm at 1e-3) and
/// the stick cannot creep along the gripper over a phase (20 steps at 1 mm would be 2 cm).
pub const CONTINUITY_SCALE: f64 = 100.0;
/// Clearance the held stick keeps from the table plane (it may pass closer to it than the
/// arms: the goal is only 2 cm above the table).
pub const STICK_TABLE_MARGIN_M: f64 = 0.002;
/// Interior points of a step check the pairs within the cull distance plus the step's sweep
/// bound (at least this) at x_t.
pub const SUBSTEP_WIDEN_M: f64 = 0.1;
/// Largest motion between two configurations whose collisions are checked (see
/// `collision_substeps`): 3 cm lets a capsule pass a 10 cm one at a 5 mm margin with at most
/// about a millimetre lost between the checks.
pub const SUBSTEP_SPACING_M: f64 = 0.03;
/// Reach of the hand's capsules beyond the last frame origin.
pub const HAND_REACH_M: f64 = 0.1;
/// Joint limits farther than this from being reached are not rows at a step.
pub const LIMIT_NEAR_RAD: f64 = 0.2;

/// The constraints of one step.
#[derive(Debug, Clone, Default)]
pub struct StepConstraints {
    pub eq: Vec<Row>,
    pub ineq: Vec<Row>,
    /// Smallest collision distance among the pairs within the cull distance (∞ if none).
    pub min_distance_m: f64,
    /// ‖TCP or stick end − goal‖ at a touch step.
    pub touch_distance_m: Option<f64>,
}

/// A scene and a skeleton's program.
#[derive(Debug, Clone)]
pub struct Problem {
    pub scene: Scene,
    pub phases: Vec<Phase>,
    pub cfg: NlpConfig,
    pub x0: State,
    /// Steps of the whole path before this problem's first step: a tail problem (from a given
    /// x_{offset} to the end) has offset > 0, and its local step t is the path's step
    /// offset + t.
    pub offset: usize,
    /// The homing cost's target (q_home; not x0, which a tail problem moves).
    pub home: [f64; DOF],
    q_lo: [f64; DOF],
    q_hi: [f64; DOF],
}

impl Problem {
    pub fn new(scene: Scene, phases: Vec<Phase>, cfg: NlpConfig) -> Self {
        let mut x0 = State::zeros();
        x0.rows_mut(0, DOF).copy_from_slice(&q_home());
        let (q_lo, q_hi) = q_limits();
        Self {
            scene,
            phases,
            cfg,
            x0,
            offset: 0,
            home: q_home(),
            q_lo,
            q_hi,
        }
    }

    /// The program of skeleton `index` of the search up to length 3 (`logic::skeletons`) in
    /// `scene`: the tests' way to a problem without the stage's tables.
    pub fn of_skeleton(scene: Scene, index: usize, cfg: NlpConfig) -> Self {
        let d = crate::logic::domain();
        let sk = &crate::logic::skeletons(&d, 3)[index];
        let g: Vec<Geometric> = sk.actions.iter().map(|a| d[*a].geometric).collect();
        Self::new(
            scene,
            phases(&g).expect("the search's skeletons are valid"),
            cfg,
        )
    }

    /// The keyframe problem (LGP's sequence bound): one step per phase, so x_k is the
    /// configuration at the end of phase k; no rest weight and no interior collision points
    /// (consecutive keyframes are far apart).
    pub fn keyframe_problem(&self) -> Problem {
        let cfg = NlpConfig {
            steps_per_phase: 1,
            rest_weight: 1.0,
            collision_substeps: 0,
            ..self.cfg.clone()
        };
        Problem {
            cfg,
            ..self.clone()
        }
    }

    /// A path of this problem through keyframes (one per phase): q linear between
    /// consecutive keyframes (from x_0), s held at the mode's value and set to the keyframe's
    /// at the phase's last step (where a grasp sets it).
    pub fn interpolate_keyframes(&self, keyframes: &[State]) -> Vec<State> {
        let t_len = self.cfg.steps_per_phase;
        let mut out = Vec::with_capacity(self.steps());
        for (k, key) in keyframes.iter().enumerate() {
            let from = if k == 0 { self.x0 } else { keyframes[k - 1] };
            for i in 1..=t_len {
                let a = i as f64 / t_len as f64;
                let mut x = from + (key - from) * a;
                x[S] = if i == t_len { key[S] } else { from[S] };
                out.push(x);
            }
        }
        out
    }

    /// The tail of this problem after step `t0` of the whole path: steps t0 + 1 ..= K·T from
    /// the given x_{t0} (the cost-to-go's problem).
    pub fn tail(&self, t0: usize, x_t0: State) -> Problem {
        Problem {
            x0: x_t0,
            offset: self.offset + t0,
            ..self.clone()
        }
    }

    /// Steps of this problem: K · T less the offset.
    pub fn steps(&self) -> usize {
        self.phases.len() * self.cfg.steps_per_phase - self.offset
    }

    /// The (0-based) phase of local step t (1-based).
    pub fn phase_of(&self, t: usize) -> usize {
        (self.offset + t - 1) / self.cfg.steps_per_phase
    }

    /// The action ending at local step t, if t is a phase's last step.
    pub fn end_at(&self, t: usize) -> Option<PhaseEnd> {
        let g = self.offset + t;
        g.is_multiple_of(self.cfg.steps_per_phase)
            .then(|| self.phases[g / self.cfg.steps_per_phase - 1].end)
    }

    /// Where the stick is at step t, given x_{t−1}.
    pub fn stick_at(&self, t: usize, x_prev: &State) -> StickPose {
        match self.phases[self.phase_of(t)].holder {
            None => self.scene.stick_resting(),
            Some(arm) => StickPose::Held {
                arm,
                s_m: x_prev[S],
                roll_rad: 0.0,
            },
        }
    }

    /// Control weight of step t.
    pub fn velocity_weight(&self, t: usize) -> f64 {
        self.cfg.control_weight
            * if (self.offset + t).is_multiple_of(self.cfg.steps_per_phase) {
                self.cfg.rest_weight
            } else {
                1.0
            }
    }

    /// The step cost f_t(x_{t−1}, x_t) and its derivatives ([`StepCost`]).
    pub fn step_cost(&self, t: usize, xp: &State, x: &State) -> StepCost {
        let w = self.velocity_weight(t);
        let wh = self.cfg.home_weight;
        let mut value = 0.0;
        let mut grad = Grad2::zeros();
        for j in 0..DOF {
            let (dq, dh) = (x[j] - xp[j], x[j] - self.home[j]);
            value += w * dq.powi(2) + wh * dh.powi(2);
            // 2·(…) rather than 2w·dq + 2w_h·dh: the solver's normal equations take half of
            // this, which is then exactly w·dq + w_h·dh, subnormal values included.
            grad[j] = 2.0 * -(w * dq);
            grad[NX + j] = 2.0 * (w * dq + wh * dh);
        }
        StepCost {
            value,
            grad,
            velocity_weight: w,
            home_weight: wh,
        }
    }

    /// The value of f_t(x_{t−1}, x_t) alone.
    pub fn cost(&self, t: usize, xp: &State, x: &State) -> f64 {
        self.step_cost(t, xp, x).value
    }

    /// The whole path's cost Σ_t f_t.
    pub fn path_cost(&self, path: &[State]) -> f64 {
        (1..=path.len())
            .map(|t| self.cost(t, self.prev(path, t), &path[t - 1]))
            .sum()
    }

    /// x_{t−1} for a path holding x_1..x_N.
    pub fn prev<'a>(&'a self, path: &'a [State], t: usize) -> &'a State {
        if t == 1 { &self.x0 } else { &path[t - 2] }
    }

    /// The constraints of step t at (x_{t−1}, x_t); `cull_m` overrides the config's cull.
    pub fn constraints(
        &self,
        t: usize,
        xp: &State,
        x: &State,
        cull_m: Option<f64>,
        out: &mut StepConstraints,
    ) {
        self.constraints_with(t, xp, x, cull_m, true, out)
    }

    /// As [`Self::constraints`]; without `grad` the collision rows' gradients are left zero
    /// (for merit evaluations that build no normal equations).
    pub fn constraints_with(
        &self,
        t: usize,
        xp: &State,
        x: &State,
        cull_m: Option<f64>,
        grad: bool,
        out: &mut StepConstraints,
    ) {
        out.eq.clear();
        out.ineq.clear();
        out.touch_distance_m = None;
        let q: [f64; DOF] = std::array::from_fn(|j| x[j]);
        let robot = fk(&q);
        let end = self.end_at(t);
        // Attachment continuity, except where a grasp sets a new s.
        if !matches!(end, Some(PhaseEnd::Grasp { .. })) {
            let mut g = Grad2::zeros();
            g[S] = -CONTINUITY_SCALE;
            g[NX + S] = CONTINUITY_SCALE;
            out.eq.push(Row {
                id: RowId::Continuity,
                value: CONTINUITY_SCALE * (x[S] - xp[S]),
                grad: g,
                prev: true,
            });
        }
        if let Some(end) = end {
            self.phase_end(t, end, &robot, xp, x, out);
        }
        // Joint limits, those within LIMIT_NEAR_RAD of being reached (the others can carry no
        // multiplier and add nothing to the merit).
        for j in 0..DOF {
            let joint = j as u8;
            for (id, value, sign) in [
                (RowId::JointUpper { joint }, x[j] - self.q_hi[j], 1.0),
                (RowId::JointLower { joint }, self.q_lo[j] - x[j], -1.0),
            ] {
                if value > -LIMIT_NEAR_RAD {
                    let mut g = Grad2::zeros();
                    g[NX + j] = sign;
                    out.ineq.push(Row {
                        id,
                        value,
                        grad: g,
                        prev: false,
                    });
                }
            }
        }
        // Collisions, margin − d ≤ 0, at x_t and at `collision_substeps` interior points of the
        // step (linear in q): a link that moves several centimetres in one step could
        // otherwise pass through an obstacle between two collision-free steps. All are
        // functions of (x_{t−1}, x_t).
        let stick = self.stick_at(t, xp);
        let cull = cull_m.unwrap_or(self.cfg.cull_m);
        out.min_distance_m = f64::INFINITY;
        let world = CollisionWorld::new(&self.scene, &robot, stick);
        let n = self.cfg.collision_substeps;
        // How many of the n interior points this step needs: a point of the bodies moves at
        // most `sweep` metres over the step; checked configurations are at most
        // SUBSTEP_SPACING_M of motion apart.
        let sweep = if n == 0 {
            0.0
        } else {
            self.sweep_bound_m(&robot, xp, x, stick)
        };
        let count = ((sweep / SUBSTEP_SPACING_M).ceil() as usize)
            .saturating_sub(1)
            .min(n);
        // Pairs within cull + the sweep at x_t are the only ones that can come within cull at
        // an interior point (no body point moves farther than the sweep over the step).
        let widen = if count > 0 {
            sweep.max(SUBSTEP_WIDEN_M)
        } else {
            0.0
        };
        let mut near = Vec::new();
        for (i, j) in world.near_pairs(cull + widen) {
            let mut d = world.pair_distance(i, j, false);
            if d.distance_m <= cull + widen {
                near.push((i, j));
            }
            if d.distance_m <= cull {
                if grad {
                    world.add_gradients(i, j, &mut d);
                }
                self.collision_row(&d, None, out);
            }
        }
        for c in 0..count {
            // Interior point k of n (an evenly spread subset when fewer are needed), weight w
            // on q_{t−1}.
            let k = (((c + 1) * (n + 1)) as f64 / (count + 1) as f64).round() as usize;
            let w = 1.0 - k as f64 / (n + 1) as f64;
            let q_mid: [f64; DOF] = std::array::from_fn(|j| w * xp[j] + (1.0 - w) * x[j]);
            let robot_mid = fk(&q_mid);
            let world_mid = CollisionWorld::new(&self.scene, &robot_mid, stick);
            for &(i, j) in &near {
                let mut d = world_mid.pair_distance(i, j, false);
                if d.distance_m <= cull {
                    if grad {
                        world_mid.add_gradients(i, j, &mut d);
                    }
                    self.collision_row(&d, Some((k as u8, w)), out);
                }
            }
        }
    }

    /// An upper bound on how far any point of the arms (and of a held stick) moves between
    /// q_{t−1} and q_t: Σ_j |Δq_j| times joint j's largest lever (the distance from its
    /// origin to any later frame at x_t, plus the hand's size and the held stick's reach),
    /// summed over both arms.
    fn sweep_bound_m(&self, robot: &RobotState, xp: &State, x: &State, stick: StickPose) -> f64 {
        let mut total = 0.0;
        for arm in Arm::BOTH {
            let st = robot.arm(arm);
            let extra = match stick {
                StickPose::Held { arm: h, s_m, .. } if h == arm => {
                    0.5 * self.scene.stick_length_m + s_m.abs()
                }
                _ => 0.0,
            };
            for j in 0..7 {
                let dq = (x[arm.offset() + j] - xp[arm.offset() + j]).abs();
                if dq == 0.0 {
                    continue;
                }
                let lever = st.frames[j..]
                    .iter()
                    .map(|f| (f.pos - st.origins[j]).norm())
                    .fold(0.0, f64::max)
                    + HAND_REACH_M
                    + extra;
                total += dq * lever;
            }
        }
        total
    }

    /// The row of one pair distance; `mid` = Some((k, w)) for interior point k whose q is
    /// w·q_{t−1} + (1 − w)·q_t.
    fn collision_row(
        &self,
        d: &world::collision::PairDistance,
        mid: Option<(u8, f64)>,
        out: &mut StepConstraints,
    ) {
        out.min_distance_m = out.min_distance_m.min(d.distance_m);
        let margin = if matches!((d.a, d.b), (Body::Stick, Body::Table)) {
            STICK_TABLE_MARGIN_M
        } else {
            self.cfg.collision_margin_m
        };
        let mut g = Grad2::zeros();
        let w = mid.map_or(0.0, |m| m.1);
        for j in 0..DOF {
            g[j] = -w * d.grad_q[j];
            g[NX + j] = -(1.0 - w) * d.grad_q[j];
        }
        // The stick hangs at s_{t−1}.
        g[S] = -d.grad_g[0];
        let id = RowId::Collision {
            a: d.a,
            b: d.b,
            point: mid.map_or(0, |m| m.0),
        };
        out.ineq.push(Row {
            id,
            value: margin - d.distance_m,
            grad: g,
            prev: mid.is_some() || d.grad_g[0] != 0.0,
        });
    }

    fn phase_end(
        &self,
        t: usize,
        end: PhaseEnd,
        robot: &RobotState,
        xp: &State,
        x: &State,
        out: &mut StepConstraints,
    ) {
        // Places an arm-local Jacobian (7 joints of `arm` at step t, then optional s columns).
        fn put(g: &mut Grad2, arm: Arm, cols: &[f64]) {
            for j in 0..7 {
                g[NX + arm.offset() + j] += cols[j];
            }
        }
        match end {
            PhaseEnd::Touch(arm) => {
                let term = terms::touch(robot, arm, &self.scene);
                out.touch_distance_m = Some(term.value.norm());
                for k in 0..TOUCH_EQ {
                    let mut g = Grad2::zeros();
                    put(
                        &mut g,
                        arm,
                        &term.jac.row(k).iter().copied().collect::<Vec<_>>(),
                    );
                    out.eq.push(Row {
                        id: RowId::Touch { axis: k as u8 },
                        value: term.value[k],
                        grad: g,
                        prev: false,
                    });
                }
            }
            PhaseEnd::TouchStick { end1 } => {
                let arm = self.phases[self.phase_of(t)]
                    .holder
                    .expect("checked by phases()");
                let term = terms::touch_stick(robot, arm, xp[S], end1, &self.scene);
                out.touch_distance_m = Some(term.value.norm());
                for k in 0..TOUCH_EQ {
                    let row: Vec<f64> = term.jac.row(k).iter().copied().collect();
                    let mut g = Grad2::zeros();
                    put(&mut g, arm, &row);
                    g[S] = row[7];
                    out.eq.push(Row {
                        id: RowId::Touch { axis: k as u8 },
                        value: term.value[k],
                        grad: g,
                        prev: true,
                    });
                }
            }
            PhaseEnd::Grasp { arm, from: None } => {
                let (eq, ineq) =
                    terms::grasp(robot, arm, x[S], &self.scene, self.cfg.grasp_margin_m);
                for k in 0..GRASP_EQ {
                    let row: Vec<f64> = eq.jac.row(k).iter().copied().collect();
                    let mut g = Grad2::zeros();
                    put(&mut g, arm, &row);
                    g[NX + S] = row[7];
                    out.eq.push(Row {
                        id: RowId::Grasp { k: k as u8 },
                        value: eq.value[k],
                        grad: g,
                        prev: false,
                    });
                }
                for k in 0..GRASP_INEQ {
                    let row: Vec<f64> = ineq.jac.row(k).iter().copied().collect();
                    let mut g = Grad2::zeros();
                    put(&mut g, arm, &row);
                    g[NX + S] = row[7];
                    out.ineq.push(Row {
                        id: RowId::GraspBound { k: k as u8 },
                        value: ineq.value[k],
                        grad: g,
                        prev: false,
                    });
                }
            }
            PhaseEnd::Grasp {
                arm,
                from: Some(old),
            } => {
                let (eq, ineq) = terms::handover(
                    robot,
                    arm,
                    old,
                    xp[S],
                    x[S],
                    &self.scene,
                    self.cfg.grasp_margin_m,
                );
                let rows = |value: f64, jac: Vec<f64>| {
                    let mut g = Grad2::zeros();
                    put(&mut g, arm, &jac[0..7]);
                    put(&mut g, old, &jac[7..14]);
                    g[S] = jac[14];
                    g[NX + S] = jac[15];
                    (value, g, jac[14] != 0.0)
                };
                for k in 0..GRASP_EQ {
                    let (value, grad, prev) =
                        rows(eq.value[k], eq.jac.row(k).iter().copied().collect());
                    out.eq.push(Row {
                        id: RowId::Grasp { k: k as u8 },
                        value,
                        grad,
                        prev,
                    });
                }
                for k in 0..GRASP_INEQ {
                    let (value, grad, prev) =
                        rows(ineq.value[k], ineq.jac.row(k).iter().copied().collect());
                    out.ineq.push(Row {
                        id: RowId::GraspBound { k: k as u8 },
                        value,
                        grad,
                        prev,
                    });
                }
            }
        }
    }
}

/// An independent check of a path (not the solver's own bookkeeping): constraint values at
/// the steps with every collision pair (no cull), joint-limit excess, and the smallest
/// collision distance along the path with `substeps` configurations per step (linear in q,
/// the stick as the step's mode puts it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathCheck {
    pub eq_violation: f64,
    pub ineq_violation: f64,
    pub touch_distance_m: f64,
    pub limit_excess_rad: f64,
    pub min_distance_m: f64,
    /// Where the smallest distance is: step t, substep, the pair.
    pub closest: Option<(usize, usize, Body, Body)>,
}

impl Problem {
    pub fn check_path(&self, path: &[State], substeps: usize) -> PathCheck {
        let mut c = PathCheck {
            eq_violation: 0.0,
            ineq_violation: f64::NEG_INFINITY,
            touch_distance_m: f64::NAN,
            limit_excess_rad: 0.0,
            min_distance_m: f64::INFINITY,
            closest: None,
        };
        let mut sc = StepConstraints::default();
        for t in 1..=path.len() {
            let (xp, x) = (self.prev(path, t), &path[t - 1]);
            self.constraints(t, xp, x, Some(f64::INFINITY), &mut sc);
            c.eq_violation = sc
                .eq
                .iter()
                .fold(c.eq_violation, |m, r| m.max(r.value.abs()));
            c.ineq_violation = sc.ineq.iter().fold(c.ineq_violation, |m, r| m.max(r.value));
            if t == path.len() {
                c.touch_distance_m = sc.touch_distance_m.unwrap_or(f64::NAN);
            }
            for j in 0..DOF {
                c.limit_excess_rad = c
                    .limit_excess_rad
                    .max(x[j] - self.q_hi[j])
                    .max(self.q_lo[j] - x[j]);
            }
            let stick = self.stick_at(t, xp);
            for k in 1..=substeps.max(1) {
                let a = k as f64 / substeps.max(1) as f64;
                let q: [f64; DOF] = std::array::from_fn(|j| xp[j] + a * (x[j] - xp[j]));
                let robot = fk(&q);
                for d in CollisionWorld::new(&self.scene, &robot, stick).distances(f64::INFINITY) {
                    if d.distance_m < c.min_distance_m {
                        c.min_distance_m = d.distance_m;
                        c.closest = Some((t, k, d.a, d.b));
                    }
                }
            }
        }
        c
    }
}
