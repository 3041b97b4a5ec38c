//! An episode in the physics world, phase by phase ([`Episode`]): what happens at the start and
//! the end of each action's phase, whoever commands q. [`replay`] drives it open loop along a
//! planned path, the check that the simulator can carry out what the kinematic planner found,
//! before it judges a learned controller.

use schemas::skeletons::ActionId;
use world::{Arm, DOF, Scene};

use crate::mcap_log::TraceStep;
use crate::physics::{SimConfig, SimWorld};

/// What decides an episode's success (DESIGN.md §9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Criteria {
    /// A grasp closes only with the TCP this close to the stick's axis (m).
    pub grasp_reach_m: f64,
    /// Success: the final distance of the TCP or the stick end to the goal below this (m).
    pub goal_m: f64,
    /// A held stick may slip this far from where it was welded (m) and still count as held.
    pub slip_m: f64,
    /// The hand's widest finger opening (m): a grasp closes only where the stick's section
    /// along the fingers' closing axis fits between them
    /// ([`SimWorld::stick_width_across_jaws`]; a Panda hand opens 8 cm).
    pub finger_opening_m: f64,
}

impl Default for Criteria {
    fn default() -> Self {
        Self {
            grasp_reach_m: 0.03,
            goal_m: 0.10,
            slip_m: 0.02,
            finger_opening_m: 0.08,
        }
    }
}

impl Outcome {
    /// The outcome of an episode that did not start: no phase, no step, and `why`.
    pub fn not_started(why: String) -> Self {
        Self {
            success: false,
            final_distance_m: f64::NAN,
            phases_completed: 0,
            steps: 0,
            goal_pressed: false,
            failure: why,
        }
    }

    /// [`Outcome::not_started`] for a scene the simulator cannot set up
    /// ([`crate::physics::setup_problem`]), or None for one it can.
    pub fn of_scene(scene: &Scene) -> Option<Self> {
        crate::physics::setup_problem(scene)
            .map(|why| Self::not_started(format!("the simulator cannot set up the scene: {why}")))
    }
}

/// How an episode ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub success: bool,
    /// Of the TCP (touch) or the stick end (touchStick) to the goal at the end (m); NaN when
    /// the episode failed before its last phase.
    pub final_distance_m: f64,
    pub phases_completed: usize,
    pub steps: usize,
    /// Whether the goal button's sensor saw anything during the last phase (rapier detects
    /// at the start of a step, so this is the poses before each of its steps).
    pub goal_pressed: bool,
    /// Why it failed; empty on success.
    pub failure: String,
}

fn arm_of_touch(a: ActionId) -> Option<Arm> {
    match a {
        ActionId::TouchL => Some(Arm::Left),
        ActionId::TouchR => Some(Arm::Right),
        _ => None,
    }
}

/// The arm of a grasp action.
pub fn arm_of_grasp(a: ActionId) -> Option<Arm> {
    match a {
        ActionId::GraspL => Some(Arm::Left),
        ActionId::GraspR => Some(Arm::Right),
        _ => None,
    }
}

/// One episode of a skeleton in a scene: the world, the phase it is in, and its record.
pub struct Episode<'a> {
    pub world: SimWorld,
    scene: Scene,
    actions: Vec<ActionId>,
    /// The phase being executed (0-based).
    phase: usize,
    pressed: bool,
    rec: Option<&'a viz::Recording>,
}

impl<'a> Episode<'a> {
    /// The world at `q0`, and phase 1 begun. With `rec`, every step is logged on a `sim_time`
    /// timeline (s): the arms at q, the stick where the physics has it, whether the button is
    /// pressed, the distance to the goal.
    pub fn new(
        scene: &Scene,
        actions: &[ActionId],
        q0: &[f64; DOF],
        sim: SimConfig,
        rec: Option<&'a viz::Recording>,
    ) -> Result<Self, viz::VizError> {
        assert!(!actions.is_empty(), "an episode of no action");
        let mut e = Self {
            world: SimWorld::new(scene, q0, sim),
            scene: *scene,
            actions: actions.to_vec(),
            phase: 0,
            pressed: false,
            rec,
        };
        if let Some(rec) = rec {
            rec.log_static_world()?;
        }
        e.begin_phase();
        e.log()?;
        Ok(e)
    }

    pub fn phase(&self) -> usize {
        self.phase
    }

    pub fn action(&self) -> ActionId {
        self.actions[self.phase]
    }

    /// Carries on with `actions` from here (the skeleton followed changed, eq. 6): those of
    /// the completed phases must be the ones executed. A new action of the current phase
    /// begins now; a hand opened for a grasp no longer pursued stays open (it passes through
    /// the stick, as a hand does after a handover).
    pub fn switch_actions(&mut self, actions: &[ActionId]) {
        assert!(
            actions.len() > self.phase && actions[..self.phase] == self.actions[..self.phase],
            "a switch from {:?} in phase {} to {actions:?}",
            self.actions,
            self.phase + 1
        );
        let changed = actions[self.phase] != self.actions[self.phase];
        self.actions = actions.to_vec();
        if changed {
            self.begin_phase();
        }
    }

    /// The state now, for a trace: `skeleton` being executed in `attempt`, with the
    /// candidates' (skeleton, actions, Ṽ).
    pub fn trace_step(
        &self,
        skeleton: u32,
        attempt: u32,
        candidates: Vec<(u32, String, f64)>,
    ) -> TraceStep {
        TraceStep {
            q: *self.q(),
            stick: self.world.stick_pose(),
            phase: self.phase,
            action: self.action().name(),
            skeleton,
            attempt,
            candidates,
        }
    }

    /// The configuration the arms are at.
    pub fn q(&self) -> &[f64; DOF] {
        self.world.q()
    }

    /// At the start of a grasp phase the grasping hand opens.
    fn begin_phase(&mut self) {
        if let Some(arm) = arm_of_grasp(self.action()) {
            self.world.open_hand(arm);
        }
    }

    /// Distance to the goal that the last action (a touch) achieves now.
    pub fn goal_distance(&self) -> f64 {
        let goal = self.scene.goal();
        let w = &self.world;
        match *self.actions.last().expect("an action") {
            ActionId::TouchStickEnd1 => (w.stick_ends().0 - goal).norm(),
            ActionId::TouchStickEnd2 => (w.stick_ends().1 - goal).norm(),
            a => (w.tcp(arm_of_touch(a).expect("a touch")) - goal).norm(),
        }
    }

    fn log(&self) -> Result<(), viz::VizError> {
        let Some(rec) = self.rec else { return Ok(()) };
        let w = &self.world;
        rec.stream
            .set_duration_secs("sim_time", w.steps() as f64 * w.config().dt);
        rec.log_scene_with_stick(&self.scene, &world::fk(w.q()), w.stick_ends())?;
        rec.log_scalar("plots/goal_distance", self.goal_distance())?;
        rec.log_scalar("plots/phase", (self.phase + 1) as f64)?;
        rec.log_scalar("plots/button", f64::from(u8::from(w.goal_pressed())))
    }

    /// One control period towards `q`.
    pub fn step(&mut self, q: &[f64; DOF]) -> Result<(), viz::VizError> {
        self.world.step(q);
        if self.phase + 1 == self.actions.len() {
            self.pressed |= self.world.goal_pressed();
        }
        self.log()
    }

    fn failed(&self, why: String) -> Outcome {
        Outcome {
            success: false,
            final_distance_m: f64::NAN,
            phases_completed: self.phase,
            steps: self.world.steps(),
            goal_pressed: self.pressed,
            failure: format!("phase {} ({}): {why}", self.phase + 1, self.action().name()),
        }
    }

    /// The current phase is over (its time is up, or its controller converged): a held stick
    /// must still be held; a grasp closes if the TCP is at the stick (and the other hand lets
    /// go: a handover); after the last phase the touch is measured. `None` while the episode
    /// goes on with the next phase.
    pub fn end_phase(&mut self, crit: &Criteria) -> Option<Outcome> {
        let a = self.action();
        if let Some(holder) = self.world.holder() {
            let (slip, angle) = self.world.grasp_slip(holder).unwrap_or((0.0, 0.0));
            // Written so that NaN fails.
            if slip.is_nan() || slip > crit.slip_m {
                return Some(self.failed(format!(
                    "the stick slipped {slip:.3} m ({angle:.2} rad) in the grasp"
                )));
            }
        }
        if let Some(arm) = arm_of_grasp(a) {
            let reach = self.world.tcp_to_stick_axis(arm);
            if reach.is_nan() || reach > crit.grasp_reach_m {
                return Some(self.failed(format!(
                    "the TCP is {reach:.3} m from the stick's axis at the grasp"
                )));
            }
            let width = self.world.stick_width_across_jaws(arm);
            if width.is_nan() || width > crit.finger_opening_m {
                let deg = self.world.jaw_misalignment(arm).asin().to_degrees();
                return Some(self.failed(format!(
                    "the fingers are {deg:.0}° off across the stick, which is {width:.3} m wide along them (they open {:.3} m)",
                    crit.finger_opening_m
                )));
            }
            let other = if arm == Arm::Left {
                Arm::Right
            } else {
                Arm::Left
            };
            let on_table = self.world.holder().is_none();
            self.world.attach(arm);
            self.world.release(other);
            self.world.close_jaws(arm, on_table);
        }
        if self.phase + 1 < self.actions.len() {
            self.phase += 1;
            self.begin_phase();
            return None;
        }
        let d = self.goal_distance();
        if d < crit.goal_m {
            Some(Outcome {
                success: true,
                final_distance_m: d,
                phases_completed: self.actions.len(),
                steps: self.world.steps(),
                goal_pressed: self.pressed,
                failure: String::new(),
            })
        } else {
            let mut o = self.failed(format!("{d:.3} m from the goal at the end"));
            o.final_distance_m = d;
            Some(o)
        }
    }
}

/// Replays `path` (q₁..q_{KT}, T = `path.len() / actions.len()` steps per phase) from `q0`
/// open loop, each phase ending after its T steps.
pub fn replay(
    scene: &Scene,
    actions: &[ActionId],
    q0: &[f64; DOF],
    path: &[[f64; DOF]],
    sim: SimConfig,
    crit: &Criteria,
    rec: Option<&viz::Recording>,
) -> Result<Outcome, viz::VizError> {
    replay_traced(scene, actions, q0, path, sim, crit, rec, None).map(|(o, _)| o)
}

/// [`replay`], with every state kept (the initial one first) when `skeleton` names the
/// skeleton the path belongs to.
#[allow(clippy::too_many_arguments)]
pub fn replay_traced(
    scene: &Scene,
    actions: &[ActionId],
    q0: &[f64; DOF],
    path: &[[f64; DOF]],
    sim: SimConfig,
    crit: &Criteria,
    rec: Option<&viz::Recording>,
    skeleton: Option<u32>,
) -> Result<(Outcome, Vec<TraceStep>), viz::VizError> {
    assert!(
        !actions.is_empty() && path.len().is_multiple_of(actions.len()),
        "a path of {} steps for {} actions",
        path.len(),
        actions.len()
    );
    if let Some(o) = Outcome::of_scene(scene) {
        return Ok((o, Vec::new()));
    }
    let t_phase = path.len() / actions.len();
    let mut e = Episode::new(scene, actions, q0, sim, rec)?;
    let mut trace = Vec::new();
    let mut keep = |e: &Episode<'_>| {
        if let Some(k) = skeleton {
            trace.push(e.trace_step(k, 0, Vec::new()));
        }
    };
    keep(&e);
    for phase in path.chunks(t_phase) {
        for q in phase {
            e.step(q)?;
            keep(&e);
        }
        if let Some(o) = e.end_phase(crit) {
            return Ok((o, trace));
        }
    }
    unreachable!("the last phase ends the episode")
}
