//! The executor of DESIGN.md §9 (paper §VI-B): Ω once on a scene's images, then in phase k the
//! time-invariant controller q ← q + π(q, c_k) with velocity limits (and disturbance noise when
//! asked), the phase switching when the controller has converged or its time is up, C turning
//! ĉ_{k+1} into c_{k+1} from φ(q) at the switch. Episodes advance together, so that the
//! networks run on batches; each has its own physics world.
//!
//! An episode has candidate skeletons. With one, it carries that skeleton out (Table II).
//! With several (eq. 6), every step it evaluates Ṽ = E_{c_k}(q) + v̄_k of each candidate
//! consistent with what has been executed (the same actions in the completed phases) and
//! follows the one with the least. After a failure it may restart from the initial
//! configuration, in a fresh world, without the skeleton that failed.
//!
//! [`stage`] is the `eval` stage's run (the worker's half of `eval_stage`); [`bench`] times
//! the executor (`tampkit bench sim`).

pub mod bench;
pub mod stage;

use learn::predict::{Predictor, SkeletonPlan};
use schemas::skeletons::ActionId;
use sim::mcap_log::TraceStep;
use sim::physics::SimConfig;
use sim::replay::{Criteria, Episode, Outcome};
use tch::Tensor;
use world::{DOF, Scene};

/// How the controllers are carried out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecConfig {
    /// Velocity limit: the largest |Δq_j| of a step (rad per control period).
    pub max_dq_rad: f64,
    /// A phase's controller has converged when every |Δq_j| of its step is below this.
    /// Under disturbance the controller keeps answering the noise, so there it is the mean
    /// motion over the last [`CONVERGED_WINDOW`] steps, (q_t − q_{t−W})/W, that must be below
    /// the larger of this and a quarter of the noise's std in every joint ([`settled`]).
    pub converged_dq_rad: f64,
    /// A phase ends after this many steps whether or not it converged (the data's phases have
    /// 20).
    pub phase_steps: usize,
    /// Gaussian noise added to q before every step (std, rad), as the MPC data injects it
    /// before each solve; 0 for none.
    pub noise_std: f64,
    /// Each episode draws its noise from its own stream, seeded by this and the episode's
    /// own seed ([`EpisodeSpec::seed`]), so that an episode ends the same in any batch.
    pub seed: u64,
    /// Restarts from the initial configuration after a failed attempt, while candidates
    /// that have not failed remain.
    pub restarts: usize,
    /// The controller holds a joint at its limit there and steps the others
    /// ([`Predictor::step_within`]); without, eq. 4's step is clamped at the limits.
    pub joint_limits: bool,
    /// Keep every state of every episode ([`EpisodeResult::trace`]).
    pub trace: bool,
    /// A scripted disturbance over the first steps of each attempt (Fig. 3).
    pub script: Option<Script>,
}

/// The switching scenario of paper Fig. 3: for the first `steps` steps of an attempt one arm
/// is held where it is and the other is pulled towards the stick, whatever the controller
/// commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Script {
    pub steps: usize,
    pub frozen: world::Arm,
    pub pulled: world::Arm,
    /// How far the pulled arm's TCP moves towards the stick's centre per step (m).
    pub pull_m: f64,
}

impl Script {
    /// Fig. 3's: the right arm held, the left pulled 2 cm a step, for 20 steps.
    pub fn fig3() -> Self {
        Self {
            steps: 20,
            frozen: world::Arm::Right,
            pulled: world::Arm::Left,
            pull_m: 0.02,
        }
    }

    /// `next` overridden for the arm held at `q` and the arm pulled from `q` towards `target`:
    /// the pulled arm's joints move by the damped least-squares step of its TCP Jacobian.
    fn apply(&self, q: &[f64; DOF], next: &mut [f64; DOF], target: &nalgebra::Vector3<f64>) {
        let fr = 7 * self.frozen as usize;
        next[fr..fr + 7].copy_from_slice(&q[fr..fr + 7]);
        let robot = world::fk(q);
        let jac = world::kinematics::all_jacobians(&robot);
        let arm = self.pulled as usize;
        let tcp = robot.arm(self.pulled).tcp().pos;
        let to = target - tcp;
        let step = if to.norm() > self.pull_m {
            to * (self.pull_m / to.norm())
        } else {
            to
        };
        let mut jm = nalgebra::SMatrix::<f64, 3, 7>::zeros();
        for c in 0..7 {
            jm.set_column(c, &jac.pos[arm][7][c]);
        }
        let jjt = jm * jm.transpose() + nalgebra::Matrix3::identity() * 1e-4;
        let dq = jm.transpose() * jjt.try_inverse().expect("a damped 3 × 3 inverse") * step;
        let off = 7 * arm;
        for c in 0..7 {
            next[off + c] = q[off + c] + dq[c];
        }
    }
}

impl Default for ExecConfig {
    fn default() -> Self {
        Self {
            max_dq_rad: 0.1,
            converged_dq_rad: 1e-3,
            phase_steps: 60,
            noise_std: 0.0,
            seed: 0,
            restarts: 0,
            joint_limits: false,
            trace: false,
            script: None,
        }
    }
}

/// Steps over which convergence under disturbance is judged ([`ExecConfig::converged_dq_rad`]).
pub const CONVERGED_WINDOW: usize = 20;

/// The mean-motion threshold under noise of std `noise_std` ([`settled`]).
pub fn noisy_threshold(cfg: &ExecConfig) -> f64 {
    cfg.converged_dq_rad.max(0.25 * cfg.noise_std)
}

/// Whether a phase under disturbance has converged: `recent` holds q after its last
/// [`CONVERGED_WINDOW`] + 1 steps, and every joint's mean motion over them is below
/// `threshold`. A controller holding its fixed point against noise of std σ moves a joint's
/// mean by about σ/10 over 20 steps; one still approaching it does by its speed, which falls
/// as it nears the point (an anchored ψ's controller slows down), so the threshold, σ/4, is
/// set low: a phase judged settled too early fails, one judged late only runs longer.
pub fn settled(recent: &std::collections::VecDeque<[f64; DOF]>, threshold: f64) -> bool {
    if recent.len() != CONVERGED_WINDOW + 1 {
        return false;
    }
    let (first, last) = (recent[0], recent[recent.len() - 1]);
    let w = CONVERGED_WINDOW as f64;
    // Written so that NaN is never settled.
    (0..DOF).all(|j| ((last[j] - first[j]) / w).abs() < threshold)
}

/// A skeleton an episode may carry out, with Ω's plan for it.
pub struct Candidate<'p> {
    pub skeleton: u32,
    pub actions: Vec<ActionId>,
    pub plan: &'p SkeletonPlan,
}

/// One episode to run in a scene.
pub struct EpisodeSpec<'p> {
    pub scene: Scene,
    /// One for a given skeleton; those predicted feasible for a scene-level episode. None
    /// makes an episode that fails at once.
    pub candidates: Vec<Candidate<'p>>,
    /// The episode's own noise seed (from its scene and skeleton, say).
    pub seed: u64,
    /// Log every step here (arms, stick, Ṽ of the candidates on `sim_time`).
    pub rec: Option<&'p viz::Recording>,
}

/// How an episode went.
#[derive(Debug, Clone)]
pub struct EpisodeResult {
    /// Of the last attempt (its `steps` counts every attempt's).
    pub outcome: Outcome,
    /// The candidate executed last; None when there was none.
    pub chosen: Option<usize>,
    /// Times the followed candidate changed within an attempt.
    pub switches: usize,
    pub restarts: usize,
    /// Every state, the initial one first (with [`ExecConfig::trace`]).
    pub trace: Vec<TraceStep>,
}

/// An episode under way.
struct Running<'a, 'p> {
    spec: &'a EpisodeSpec<'p>,
    ep: Episode<'p>,
    /// The actions of the completed phases.
    done: Vec<ActionId>,
    /// q at the start and at every switch so far (C's observations).
    switch_q: Vec<[f64; DOF]>,
    /// c of each candidate in the current phase, made at the phase's start.
    c: Vec<Option<Tensor>>,
    failed: Vec<bool>,
    chosen: usize,
    /// Whether the current attempt has chosen yet (its first choice is no switch).
    chose: bool,
    in_phase: usize,
    /// q after each step of the phase, the last `CONVERGED_WINDOW` + 1 (under disturbance).
    recent: std::collections::VecDeque<[f64; DOF]>,
    switches: usize,
    restarts: usize,
    steps_before: usize,
    rng: world::rng::SplitMix64,
    trace: Vec<TraceStep>,
}

fn fresh_episode<'p>(
    spec: &EpisodeSpec<'p>,
    actions: &[ActionId],
    q0: &[f64; DOF],
    sim: SimConfig,
) -> Episode<'p> {
    Episode::new(&spec.scene, actions, q0, sim, spec.rec).expect("a recording")
}

impl<'a, 'p> Running<'a, 'p> {
    fn consistent(&self, i: usize) -> bool {
        let a = &self.spec.candidates[i].actions;
        !self.failed[i] && a.len() > self.done.len() && a[..self.done.len()] == self.done[..]
    }

    fn record(&mut self, cands: Vec<(u32, String, f64)>, keep: bool) {
        if !keep {
            return;
        }
        let k = self.spec.candidates[self.chosen].skeleton;
        let step = self.ep.trace_step(k, self.restarts as u32, cands);
        self.trace.push(step);
    }
}

/// A skeleton's actions by their logic names, `-`-joined (`grasp(R)-touchStick(end2)`).
pub(crate) fn joined(actions: &[ActionId]) -> String {
    actions
        .iter()
        .map(|a| a.name())
        .collect::<Vec<_>>()
        .join("-")
}

/// Runs every episode of `specs` from q_home to its end, all advancing step by step together.
pub fn execute(
    pred: &Predictor,
    specs: &[EpisodeSpec<'_>],
    cfg: &ExecConfig,
    sim: SimConfig,
    crit: &Criteria,
) -> Vec<EpisodeResult> {
    let q0 = world::q_home();
    let (lo, hi) = world::kinematics::q_limits();
    let noisy_converged = noisy_threshold(cfg);
    let mut out: Vec<Option<EpisodeResult>> = vec![None; specs.len()];
    let mut run: Vec<Option<Running<'_, '_>>> = specs
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let unstarted = Outcome::of_scene(&s.scene).or_else(|| {
                s.candidates
                    .is_empty()
                    .then(|| Outcome::not_started("no skeleton predicted feasible".into()))
            });
            if let Some(outcome) = unstarted {
                out[i] = Some(EpisodeResult {
                    outcome,
                    chosen: None,
                    switches: 0,
                    restarts: 0,
                    trace: Vec::new(),
                });
                return None;
            }
            let ep = fresh_episode(s, &s.candidates[0].actions, &q0, sim);
            Some(Running {
                spec: s,
                ep,
                done: Vec::new(),
                switch_q: vec![q0],
                c: (0..s.candidates.len()).map(|_| None).collect(),
                failed: vec![false; s.candidates.len()],
                chosen: 0,
                chose: false,
                in_phase: 0,
                recent: std::collections::VecDeque::new(),
                switches: 0,
                restarts: 0,
                steps_before: 0,
                rng: world::rng::SplitMix64::new(
                    cfg.seed ^ s.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15),
                ),
                trace: Vec::new(),
            })
        })
        .collect();
    for r in run.iter_mut().flatten() {
        r.record(Vec::new(), cfg.trace);
    }
    loop {
        // The disturbance first (the arm displaced), then the controllers' answers from there:
        // one row per (active episode, consistent candidate).
        let mut rows: Vec<(usize, usize)> = Vec::new();
        let mut qs: Vec<[f64; DOF]> = Vec::new();
        let mut cs: Vec<Tensor> = Vec::new();
        let mut noisy: Vec<Option<[f64; DOF]>> = vec![None; specs.len()];
        for (i, r) in run.iter_mut().enumerate() {
            let Some(r) = r else { continue };
            let mut q = *r.ep.q();
            if cfg.noise_std > 0.0 {
                for j in 0..DOF {
                    q[j] = (q[j] + cfg.noise_std * r.rng.gaussian()).clamp(lo[j], hi[j]);
                }
            }
            noisy[i] = Some(q);
            for k in 0..r.spec.candidates.len() {
                if !r.consistent(k) {
                    continue;
                }
                let c = r.c[k]
                    .get_or_insert_with(|| pred.adapt(r.spec.candidates[k].plan, &r.switch_q));
                cs.push(c.shallow_clone());
                qs.push(q);
                rows.push((i, k));
            }
        }
        if rows.is_empty() {
            break;
        }
        let limits = (lo, hi);
        let (dqs, es) = pred.step_within(
            &qs,
            &Tensor::stack(&cs, 0),
            cfg.joint_limits.then_some(&limits),
        );
        let mut at = 0;
        while at < rows.len() {
            let i = rows[at].0;
            let mut end = at;
            while end < rows.len() && rows[end].0 == i {
                end += 1;
            }
            let r = run[i].as_mut().expect("an active episode");
            let phase = r.done.len();
            // Ṽ = E_{c_k}(q) + v̄_k of each candidate; the least is followed.
            let v: Vec<(usize, f64)> = (at..end)
                .map(|row| {
                    let k = rows[row].1;
                    (k, es[row] + r.spec.candidates[k].plan.v_bar[phase])
                })
                .collect();
            // The first of equals; a NaN Ṽ is never the least.
            let pick = (0..v.len()).fold(0, |p, n| if v[n].1 < v[p].1 { n } else { p });
            let k = v[pick].0;
            if k != r.chosen || !r.chose {
                if r.chose {
                    r.switches += 1;
                }
                r.chosen = k;
                r.chose = true;
                r.ep.switch_actions(&r.spec.candidates[k].actions);
            }
            if let Some(rec) = r.spec.rec {
                for &(kk, val) in &v {
                    let cand = &r.spec.candidates[kk];
                    let _ = rec.log_scalar(&format!("plots/v_tilde/sk{:02}", cand.skeleton), val);
                }
            }
            let q = noisy[i].expect("a noisy q");
            let dq = &dqs[at + pick];
            let mut next = q;
            // NaN counts as not converged (f64::max would drop it).
            let mut largest = 0.0f64;
            for j in 0..DOF {
                let d = dq[j].clamp(-cfg.max_dq_rad, cfg.max_dq_rad);
                largest = if d.is_nan() {
                    f64::NAN
                } else {
                    largest.max(d.abs())
                };
                next[j] = (q[j] + d).clamp(lo[j], hi[j]);
            }
            if let Some(sc) = &cfg.script
                && r.ep.world.steps() < sc.steps
            {
                let at = r.ep.world.stick_pose().pos;
                sc.apply(r.ep.q(), &mut next, &at);
                for j in 0..DOF {
                    next[j] = next[j].clamp(lo[j], hi[j]);
                }
            }
            r.ep.step(&next).expect("a recording");
            r.in_phase += 1;
            let cands: Vec<(u32, String, f64)> = if cfg.trace {
                v.iter()
                    .map(|&(kk, val)| {
                        let c = &r.spec.candidates[kk];
                        (c.skeleton, joined(&c.actions), val)
                    })
                    .collect()
            } else {
                Vec::new()
            };
            r.record(cands, cfg.trace);
            at = end;
            let done = if cfg.noise_std > 0.0 {
                r.recent.push_back(*r.ep.q());
                if r.recent.len() > CONVERGED_WINDOW + 1 {
                    r.recent.pop_front();
                }
                settled(&r.recent, noisy_converged)
            } else {
                // Written so that NaN is never converged.
                largest < cfg.converged_dq_rad
            };
            if !done && r.in_phase < cfg.phase_steps {
                continue;
            }
            r.recent.clear();
            let action = r.ep.action();
            match r.ep.end_phase(crit) {
                None => {
                    r.done.push(action);
                    r.switch_q.push(*r.ep.q());
                    r.c.iter_mut().for_each(|c| *c = None);
                    r.in_phase = 0;
                }
                Some(mut o) => {
                    // A grasp that missed: how far the phase's own target was from the stick
                    // tells a wrong target (Ω) from a controller that stopped short of it.
                    if let (Some(arm), Some(c)) =
                        (sim::replay::arm_of_grasp(action), &r.c[r.chosen])
                        && !o.success
                        && let Some(p) = pred.target_tcp(r.ep.q(), c, arm)
                    {
                        // In the plane and in height apart: a target at the right place
                        // on the table but at the wrong height misses as well.
                        let p: nalgebra::Vector3<f64> = p.into();
                        let axis_z = r.ep.world.stick_pose().pos.z;
                        let level = nalgebra::Vector3::new(p.x, p.y, axis_z);
                        // And whether the controller got there, and whether the hand
                        // pushed the stick on its way.
                        o.failure += &format!(
                            " (its target φ* is {:.3} m from the axis: {:.3} m in the table plane, {:+.3} m in height; the TCP ended {:.3} m from φ*'s; the stick moved {:.3} m)",
                            r.ep.world.point_to_stick_axis(&p),
                            r.ep.world.point_to_stick_axis(&level),
                            p.z - axis_z,
                            (r.ep.world.tcp(arm) - p).norm(),
                            r.ep.world.stick_moved_m()
                        );
                        if let Some(w) = pred.target_weights(c, arm) {
                            o.failure += &weights_reason(&w, arm, &level, axis_z, &r.ep.world);
                        }
                        o.failure += &stall_reason(r.ep.q(), arm, &p);
                        // A handover: whether the holder got to its own target, which is
                        // where the stick was to be taken.
                        if let Some(holder) = r.ep.world.holder()
                            && let Some(h) = pred.target_tcp(r.ep.q(), c, holder)
                        {
                            let h: nalgebra::Vector3<f64> = h.into();
                            let (from, at) = reach_and_limits(r.ep.q(), holder, &h);
                            o.failure += &format!(
                                "; the holder's TCP ended {:.3} m from its φ*'s, which is {from:.3} m from its shoulder, its joints at a limit: [{at}]",
                                (r.ep.world.tcp(holder) - h).norm()
                            );
                        }
                        // Whether the phase converged or ran out of time, and how fast the
                        // controller still moved then.
                        o.failure += &format!(
                            "; the phase ran {} steps, its last largest |Δq_j| {largest:.4} rad",
                            r.in_phase
                        );
                    }
                    // A touch with the stick that missed: whether the holder's target would
                    // put the end on the goal, and whether the hand got there.
                    if let (Some(end), Some(arm), Some(c)) = (
                        stick_end_of_touch(action),
                        r.ep.world.holder(),
                        &r.c[r.chosen],
                    ) && !o.success
                        && let Some(p) = pred.target_tcp(r.ep.q(), c, arm)
                    {
                        let p: nalgebra::Vector3<f64> = p.into();
                        let w = &r.ep.world;
                        let (e1, e2) = w.stick_ends();
                        let tip = if end == 1 { e1 } else { e2 };
                        // The TCP that would put the end on the goal with the stick held as
                        // it is now, moved without turning.
                        let there = r.spec.scene.goal() - (tip - w.tcp(arm));
                        o.failure += &format!(
                            " (the holder's target φ* is {:.3} m from the TCP that would put the end on the goal without turning the stick, {:.3} m in the table plane; the TCP ended {:.3} m from φ*'s",
                            (p - there).norm(),
                            (p - there).xy().norm(),
                            (w.tcp(arm) - p).norm(),
                        );
                        // Whether φ*'s pose would put the end on the goal with the stick as
                        // the hand holds it, and how far the hand's turn fell short of φ*'s.
                        if let Some(hand) = pred.target_hand(w.q(), c, arm) {
                            let (end, yaw) = held_end_at(&hand, &world::fk(w.q()), arm, &tip);
                            o.failure += &format!(
                                "; at φ*'s pose the end would be {:.3} m from the goal, and the hand's x axis ended {:.0}° in yaw from φ*'s",
                                (end - r.spec.scene.goal()).norm(),
                                yaw.to_degrees()
                            );
                        }
                        o.failure += &stall_reason(w.q(), arm, &p);
                        o.failure += &format!(
                            "; the phase ran {} steps, its last largest |Δq_j| {largest:.4} rad)",
                            r.in_phase
                        );
                    }
                    r.failed[r.chosen] = true;
                    let left = (0..r.spec.candidates.len()).any(|k| !r.failed[k]);
                    if !o.success && r.restarts < cfg.restarts && left {
                        // Back to the initial configuration, the stick where it lay.
                        r.steps_before += o.steps;
                        r.restarts += 1;
                        let first = (0..r.spec.candidates.len())
                            .find(|&k| !r.failed[k])
                            .expect("a candidate left");
                        r.chosen = first;
                        r.chose = false;
                        r.ep = fresh_episode(r.spec, &r.spec.candidates[first].actions, &q0, sim);
                        r.done.clear();
                        r.switch_q = vec![q0];
                        r.c.iter_mut().for_each(|c| *c = None);
                        r.in_phase = 0;
                        r.record(Vec::new(), cfg.trace);
                        continue;
                    }
                    o.steps += r.steps_before;
                    let r = run[i].take().expect("an active episode");
                    out[i] = Some(EpisodeResult {
                        outcome: o,
                        chosen: Some(r.chosen),
                        switches: r.switches,
                        restarts: r.restarts,
                        trace: r.trace,
                    });
                }
            }
        }
    }
    out.into_iter()
        .map(|o| o.expect("every episode ended"))
        .collect()
}

/// The part of a missed grasp's failure that says where φ*'s hand came from: its distance in
/// the plane from the stick as Ω read it (`level`: φ*'s TCP at the axis's height), how far
/// Ω's ends are from the real axis, and the weights of φ*'s translation summed over the
/// stick's ends, its centre, the goal and the TCPs. A target off Ω's stick is the weights'
/// error; a target on Ω's stick but off the real one is Ω's reading of the scene.
fn weights_reason(
    w: &learn::predict::TargetWeights,
    arm: world::Arm,
    level: &nalgebra::Vector3<f64>,
    axis_z: f64,
    world: &sim::physics::SimWorld,
) -> String {
    let at = |i: usize| nalgebra::Vector3::new(w.points[i][0], w.points[i][1], axis_z);
    let (e1, e2) = (at(2), at(3));
    let off = world::collision::point_segment_distance(level, &e2, &e1);
    let own = 4 + arm as usize;
    let other = 4 + (1 - arm as usize);
    let b = &w.weights;
    let own_weight = if w.affine {
        1.0 - (0..b.len())
            .filter(|&j| j != own)
            .map(|j| b[j])
            .sum::<f64>()
    } else {
        b[own]
    };
    format!(
        " (φ* is {off:.3} m in the plane from Ω's stick, whose ends are {:.3} and {:.3} m from the stick's axis; φ*'s weights: ends {:+.2}, centre {:+.2}, goal {:+.2}, own TCP {own_weight:+.2}, other TCP {:+.2})",
        world.point_to_stick_axis(&e1),
        world.point_to_stick_axis(&e2),
        b[2] + b[3],
        b[1],
        b[0],
        b[other],
    )
}

/// Which end of the stick a touch with it touches (1 or 2); None for another action.
/// Why a controller may have stopped short of φ*'s TCP `target`: how far that is from `arm`'s
/// shoulder (its second joint's axis, which a Panda reaches about 0.85 m from), and which of
/// the arm's joints ended at a limit of `q` (1-based, within 1e-3 rad).
fn stall_reason(q: &[f64; DOF], arm: world::Arm, target: &nalgebra::Vector3<f64>) -> String {
    let (from, at) = reach_and_limits(q, arm, target);
    format!("; φ*'s TCP is {from:.3} m from the shoulder, the arm's joints at a limit: [{at}]")
}

/// How far `target` is from `arm`'s shoulder, and the arm's joints that are at a limit at `q`
/// (1-based, each with its limit, `7 high`, `, `-joined).
fn reach_and_limits(
    q: &[f64; DOF],
    arm: world::Arm,
    target: &nalgebra::Vector3<f64>,
) -> (f64, String) {
    let base = world::kinematics::base_pose(arm);
    let shoulder = base.transform(&nalgebra::Vector3::new(
        0.0,
        0.0,
        world::kinematics::DH_D_M[0],
    ));
    let (lo, hi) = world::kinematics::q_limits();
    let o = arm.offset();
    let at: Vec<String> = (0..world::kinematics::DOF_ARM)
        .filter_map(|j| {
            if q[o + j] - lo[o + j] < 1e-3 {
                Some(format!("{} low", j + 1))
            } else if hi[o + j] - q[o + j] < 1e-3 {
                Some(format!("{} high", j + 1))
            } else {
                None
            }
        })
        .collect();
    ((target - shoulder).norm(), at.join(", "))
}

/// Where the stick's end `tip` (held by `arm` of `robot`) would be with the hand at the pose of
/// φ*'s points `hand`, and the yaw (rad, in [−π, π]) from φ*'s x axis to the hand's.
fn held_end_at(
    hand: &[f64; 9],
    robot: &world::RobotState,
    arm: world::Arm,
    tip: &nalgebra::Vector3<f64>,
) -> (nalgebra::Vector3<f64>, f64) {
    use nalgebra::{Matrix3, Vector3};
    let tcp = robot.arm(arm).tcp();
    let local = tcp.rot.transpose() * (tip - tcp.pos);
    let (p, [x, y, z]) = learn::rigid::frame(hand);
    let rot = Matrix3::from_columns(&[Vector3::from(x), Vector3::from(y), Vector3::from(z)]);
    let now = tcp.rot.column(0);
    let yaw = (now.y.atan2(now.x) - x[1].atan2(x[0]) + std::f64::consts::PI)
        .rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    (Vector3::from(p) + rot * local, yaw)
}

fn stick_end_of_touch(a: ActionId) -> Option<u8> {
    match a {
        ActionId::TouchStickEnd1 => Some(1),
        ActionId::TouchStickEnd2 => Some(2),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Claimed: a missed grasp's weights part says how far φ* is from Ω's stick (to the
    /// segment between Ω's ends, in the plane), how far Ω's ends are from the real axis, and
    /// the weights summed per kind, the own TCP's affine weight being 1 − Σ of the others'.
    #[test]
    fn a_grasps_weights_part_measures_from_omegas_stick() {
        let scene = Scene::new([0.5, 0.6], [-0.3, 0.3], 0.0, 0.4);
        let world = sim::physics::SimWorld::new(&scene, &world::q_home(), SimConfig::default());
        let z = world.stick_pose().pos.z;
        // Ω read end 1 right and end 2 2 cm off the axis, across it.
        let points = vec![
            [0.5, 0.6],
            [-0.3, 0.3],
            [-0.1, 0.3],
            [-0.5, 0.32],
            [0.3, 0.2],
            [0.3, -0.2],
        ];
        let w = learn::predict::TargetWeights {
            affine: true,
            weights: vec![0.1, 0.2, 0.3, 0.15, 0.05, 0.25],
            points,
        };
        // 5 cm across Ω's stick from end 1, beyond it along the axis: 5 cm from the segment.
        let level = nalgebra::Vector3::new(-0.1, 0.25, z);
        let said = weights_reason(&w, world::Arm::Right, &level, z, &world);
        for part in [
            "φ* is 0.050 m in the plane from Ω's stick",
            "whose ends are 0.000 and 0.020 m from the stick's axis",
            "ends +0.45, centre +0.20, goal +0.10",
            // The right hand's own TCP weighs 1 − (0.1 + 0.2 + 0.3 + 0.15 + 0.05) = 0.2.
            "own TCP +0.20, other TCP +0.05",
        ] {
            assert!(said.contains(part), "{part:?} not in {said:?}");
        }
    }

    /// Claimed: the stall reason measures from the shoulder (the base raised by d₁) and lists
    /// the joints at a limit, 1-based, with the limit they are at, of the named arm only.
    #[test]
    fn a_stall_reason_names_the_joints_at_their_limits() {
        let mut q = world::q_home();
        let (lo, hi) = world::kinematics::q_limits();
        q[3] = lo[3];
        q[7 + 6] = hi[7 + 6];
        let base = world::kinematics::base_pose(world::Arm::Left).pos;
        let target = base + nalgebra::Vector3::new(0.0, 0.6, world::kinematics::DH_D_M[0]);
        let left = stall_reason(&q, world::Arm::Left, &target);
        assert!(
            left.contains("is 0.600 m from the shoulder") && left.contains("limit: [4 low]"),
            "{left}"
        );
        let right = stall_reason(&q, world::Arm::Right, &target);
        assert!(right.contains("limit: [7 high]"), "{right}");
    }

    /// Claimed: with φ*'s points the hand's own pose turned by 30° about the vertical through
    /// its TCP, a held point 0.25 m along the hand's x axis would be where that turn takes it,
    /// and the hand's yaw is −30° from φ*'s; at the hand's own pose, the point itself and 0°.
    #[test]
    fn a_held_end_at_targets_pose_moves_with_the_hand() {
        let robot = world::fk(&world::q_home());
        let arm = world::Arm::Left;
        let tcp = robot.arm(arm).tcp();
        let tip = tcp.pos + tcp.rot.column(0) * 0.25;
        let (phi, _) = world::features::phi(&robot);
        let own: [f64; 9] = std::array::from_fn(|i| phi[i]);
        let (end, yaw) = held_end_at(&own, &robot, arm, &tip);
        assert!((end - tip).norm() < 1e-9 && yaw.abs() < 1e-9, "{end} {yaw}");
        let turn = nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            std::f64::consts::FRAC_PI_6,
        );
        let turned: [f64; 9] = std::array::from_fn(|i| {
            let k = i / 3;
            let v = nalgebra::Vector3::new(own[3 * k], own[3 * k + 1], own[3 * k + 2]) - tcp.pos;
            (tcp.pos + turn * v)[i % 3]
        });
        let (end, yaw) = held_end_at(&turned, &robot, arm, &tip);
        let want = tcp.pos + turn * (tip - tcp.pos);
        assert!((end - want).norm() < 1e-9, "{end} against {want}");
        assert!(
            (yaw + std::f64::consts::FRAC_PI_6).abs() < 1e-9,
            "yaw {yaw}"
        );
    }
}
