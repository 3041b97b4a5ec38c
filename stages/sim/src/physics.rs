//! The physics world of the evaluation (DESIGN.md §9) on rapier3d-f64.
//!
//! - The table is a fixed box with its top at z = 0; the floor is not modelled (nothing
//!   reaches it in an episode that counts).
//! - The stick is a dynamic box of the scene's length and a square section of side 2r (rapier
//!   has no rolling friction, so a capsule would roll away at the first touch), damped.
//! - Each arm link frame is a kinematic position-based body carrying the link's capsules of
//!   `world::collision::ARM_CAPSULES`; [`SimWorld::step`] sets every body's next pose from the
//!   forward kinematics of the commanded q, so that a moving link pushes the stick with the
//!   velocity of its motion (a teleported body would push nothing).
//! - The goal button is a fixed sensor. Sensors ignore kinematic–fixed pairs by default, so it
//!   also accepts them: the arms' links are kinematic.
//! - A grasp is a fixed joint between the hand's body (palm and fingers, TCP frame) and the
//!   stick, welded where the two are when the grasp phase ends, with contacts between them off.
//!   With [`SimConfig::jaws_align`] the closing fingers then turn the stick into their plane
//!   ([`SimWorld::close_jaws`]), as two parallel pads squeezing a round stick do.
//!   A hand's colliders stop touching the stick from the start of its grasp phase on: the
//!   fingers are open around the stick while it closes in, closed on it while it holds, and
//!   open again once it lets go in a handover.
//!
//! The time step is the control period (one step of the LGP path), and the stick never
//! sleeps: a held or pushed stick must follow every step, and there is one dynamic body.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rapier3d_f64::glamx::{DPose3, DQuat, DVec3};
use rapier3d_f64::prelude::*;

use world::collision::{ARM_CAPSULES, BASE_FRAME, HAND_GROUPS};
use world::kinematics::{Pose, base_pose};
use world::scene::{BUTTON_RADIUS_M, GOAL_HEIGHT_M, TABLE_THICKNESS_M, TABLE_X_M, TABLE_Y_M};
use world::{Arm, DOF, Scene, fk};

/// Physical settings of the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Control period and physics step (s).
    pub dt: f64,
    /// The stick's density (kg/m³): about that of wood.
    pub stick_density: f64,
    pub stick_friction: f64,
    pub table_friction: f64,
    pub stick_linear_damping: f64,
    pub stick_angular_damping: f64,
    /// Solver substeps per step.
    pub solver_iterations: usize,
    /// A closing grasp turns the stick into the fingers' plane ([`SimWorld::close_jaws`]);
    /// false welds it at whatever angle the hand met it.
    pub jaws_align: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            dt: 0.1,
            stick_density: 600.0,
            stick_friction: 0.6,
            table_friction: 0.6,
            stick_linear_damping: 0.5,
            stick_angular_damping: 1.0,
            solver_iterations: 8,
            jaws_align: true,
        }
    }
}

/// Collision groups: the stick, each hand, the other links, the table, the goal sensor.
const G_STICK: Group = Group::GROUP_1;
const G_HAND: [Group; 2] = [Group::GROUP_2, Group::GROUP_3];
const G_LINK: Group = Group::GROUP_4;
const G_TABLE: Group = Group::GROUP_5;
const G_GOAL: Group = Group::GROUP_6;

/// One arm link frame's kinematic body: the base (`frame` = [`BASE_FRAME`]) or joint frame
/// 1..7 / the TCP frame (0..=7).
#[derive(Debug, Clone, Copy)]
struct LinkBody {
    arm: Arm,
    frame: u8,
    body: RigidBodyHandle,
}

/// The world of one episode.
pub struct SimWorld {
    cfg: SimConfig,
    scene: Scene,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    params: IntegrationParameters,
    islands: IslandManager,
    broad_phase: DefaultBroadPhase,
    narrow_phase: NarrowPhase,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    pipeline: PhysicsPipeline,
    links: Vec<LinkBody>,
    /// Per arm: its TCP-frame body (palm and fingers) and their colliders.
    hands: [RigidBodyHandle; 2],
    hand_colliders: [Vec<ColliderHandle>; 2],
    stick: RigidBodyHandle,
    goal: ColliderHandle,
    /// Per arm: the grasp joint while it holds the stick.
    grasps: [Option<ImpulseJointHandle>; 2],
    /// Per arm: its hand no longer touches the stick (see the module's notes).
    hand_open: [bool; 2],
    q: [f64; DOF],
    steps: usize,
}

/// tampkit's pose as rapier's.
pub fn to_rapier(p: &Pose) -> DPose3 {
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(p.rot));
    DPose3::from_parts(DVec3::from(p.pos), DQuat::from(r))
}

/// rapier's pose as tampkit's.
pub fn from_rapier(p: &DPose3) -> Pose {
    let r = UnitQuaternion::from(p.rotation);
    Pose {
        rot: *r.to_rotation_matrix().matrix(),
        pos: Vector3::from(p.translation),
    }
}

fn link_pose(robot: &world::RobotState, arm: Arm, frame: u8) -> Pose {
    if frame == BASE_FRAME {
        base_pose(arm)
    } else {
        robot.arm(arm).frames[frame as usize]
    }
}

/// Why the simulator cannot set up `scene`, if it cannot: a value that is not finite, a stick
/// without length or thickness, or a stick's centre or the goal off the table. A scene row
/// that the scenes stage did not make can hold any of these, and rapier does not refuse them.
pub fn setup_problem(scene: &Scene) -> Option<String> {
    let values = [
        ("the goal's x", scene.goal_xy_m[0]),
        ("the goal's y", scene.goal_xy_m[1]),
        ("the stick's x", scene.stick_xy_m[0]),
        ("the stick's y", scene.stick_xy_m[1]),
        ("the stick's yaw", scene.stick_yaw_rad),
        ("the stick's length", scene.stick_length_m),
        ("the stick's radius", scene.stick_radius_m),
    ];
    if let Some((what, v)) = values.iter().find(|(_, v)| !v.is_finite()) {
        return Some(format!("{what} is {v}"));
    }
    if scene.stick_length_m <= 0.0 || scene.stick_radius_m <= 0.0 {
        return Some(format!(
            "the stick is {} m long and {} m thick",
            scene.stick_length_m, scene.stick_radius_m
        ));
    }
    let on_table = |p: [f64; 2]| {
        (TABLE_X_M[0]..=TABLE_X_M[1]).contains(&p[0])
            && (TABLE_Y_M[0]..=TABLE_Y_M[1]).contains(&p[1])
    };
    for (what, p) in [
        ("the stick's centre", scene.stick_xy_m),
        ("the goal", scene.goal_xy_m),
    ] {
        if !on_table(p) {
            return Some(format!(
                "{what} ({:.3}, {:.3}) m is off the table (x in [{}, {}], y in [{}, {}])",
                p[0], p[1], TABLE_X_M[0], TABLE_X_M[1], TABLE_Y_M[0], TABLE_Y_M[1]
            ));
        }
    }
    None
}

impl SimWorld {
    /// The scene's table, goal and resting stick, and the arms at `q0`.
    pub fn new(scene: &Scene, q0: &[f64; DOF], cfg: SimConfig) -> Self {
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let all_but = |g: Group| Group::ALL & !g;
        let groups = |m: Group, f: Group| InteractionGroups::new(m, f, InteractionTestMode::And);

        let table = bodies.insert(RigidBodyBuilder::fixed().translation(DVec3::new(
            0.5 * (TABLE_X_M[0] + TABLE_X_M[1]),
            0.5 * (TABLE_Y_M[0] + TABLE_Y_M[1]),
            -0.5 * TABLE_THICKNESS_M,
        )));
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(
                0.5 * (TABLE_X_M[1] - TABLE_X_M[0]),
                0.5 * (TABLE_Y_M[1] - TABLE_Y_M[0]),
                0.5 * TABLE_THICKNESS_M,
            )
            .friction(cfg.table_friction)
            .collision_groups(groups(G_TABLE, Group::ALL)),
            table,
            &mut bodies,
        );

        // The button: a disk on the table whose sensed zone reaches 4 cm above the goal point:
        // the fingers' collision capsule ends 2.3 cm short of the TCP, so a hand whose TCP is
        // on the goal touches the zone.
        let g = scene.goal();
        let half_h = 0.5 * (GOAL_HEIGHT_M + 0.04);
        let goal = colliders.insert(
            ColliderBuilder::cylinder(half_h, BUTTON_RADIUS_M)
                .translation(DVec3::new(g.x, g.y, half_h))
                .rotation(DVec3::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0))
                .sensor(true)
                .active_collision_types(
                    ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_FIXED,
                )
                .collision_groups(groups(G_GOAL, all_but(G_TABLE))),
        );

        let r = scene.stick_radius_m;
        let rest = scene.stick_resting().pose(&fk(q0), r);
        let stick = bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(to_rapier(&rest))
                .linear_damping(cfg.stick_linear_damping)
                .angular_damping(cfg.stick_angular_damping)
                .ccd_enabled(true)
                .can_sleep(false),
        );
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(0.5 * scene.stick_length_m, r, r)
                .density(cfg.stick_density)
                .friction(cfg.stick_friction)
                .collision_groups(groups(G_STICK, Group::ALL)),
            stick,
            &mut bodies,
        );

        let robot = fk(q0);
        let mut links = Vec::new();
        let mut hands = [RigidBodyHandle::invalid(); 2];
        let mut hand_colliders: [Vec<ColliderHandle>; 2] = [Vec::new(), Vec::new()];
        for arm in Arm::BOTH {
            let mut frames: Vec<u8> = ARM_CAPSULES.iter().map(|c| c.frame).collect();
            frames.dedup();
            for frame in frames {
                let body = bodies.insert(
                    RigidBodyBuilder::kinematic_position_based()
                        .pose(to_rapier(&link_pose(&robot, arm, frame))),
                );
                for (gi, c) in ARM_CAPSULES.iter().enumerate() {
                    if c.frame != frame {
                        continue;
                    }
                    let hand = HAND_GROUPS.contains(&(gi as u8));
                    let member = if hand { G_HAND[arm as usize] } else { G_LINK };
                    let h = colliders.insert_with_parent(
                        ColliderBuilder::capsule_from_endpoints(
                            DVec3::from(c.a),
                            DVec3::from(c.b),
                            c.radius_m,
                        )
                        .collision_groups(groups(member, Group::ALL)),
                        body,
                        &mut bodies,
                    );
                    if hand {
                        hands[arm as usize] = body;
                        hand_colliders[arm as usize].push(h);
                    }
                }
                links.push(LinkBody { arm, frame, body });
            }
        }
        let params = IntegrationParameters {
            dt: cfg.dt,
            num_solver_iterations: cfg.solver_iterations,
            ..IntegrationParameters::default()
        };
        Self {
            cfg,
            scene: *scene,
            bodies,
            colliders,
            params,
            islands: IslandManager::new(),
            broad_phase: DefaultBroadPhase::new(),
            narrow_phase: NarrowPhase::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            pipeline: PhysicsPipeline::new(),
            links,
            hands,
            hand_colliders,
            stick,
            goal,
            grasps: [None, None],
            hand_open: [false, false],
            q: *q0,
            steps: 0,
        }
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The arms' configuration after the last step.
    pub fn q(&self) -> &[f64; DOF] {
        &self.q
    }

    pub fn steps(&self) -> usize {
        self.steps
    }

    /// One control period: every link body moves to its pose at `q` over the step, and the
    /// stick follows what touches or holds it.
    pub fn step(&mut self, q: &[f64; DOF]) {
        let robot = fk(q);
        for l in &self.links {
            let pose = to_rapier(&link_pose(&robot, l.arm, l.frame));
            self.bodies[l.body].set_next_kinematic_position(pose);
        }
        self.pipeline.step(
            DVec3::new(0.0, 0.0, -9.81),
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        self.q = *q;
        self.steps += 1;
    }

    /// The stick's pose (world from stick: origin at its centre, x towards end 1).
    pub fn stick_pose(&self) -> Pose {
        from_rapier(self.bodies[self.stick].position())
    }

    /// How far the stick's centre has moved in the table plane from where the scene laid it
    /// (m): a hand that pushes the stick away before its grasp closes shows here.
    pub fn stick_moved_m(&self) -> f64 {
        let p = self.stick_pose().pos;
        let [x, y] = self.scene.stick_xy_m;
        (p.x - x).hypot(p.y - y)
    }

    /// End 1 and end 2 of the stick's axis.
    pub fn stick_ends(&self) -> (Vector3<f64>, Vector3<f64>) {
        let p = self.stick_pose();
        let half = p.rot.column(0) * (0.5 * self.scene.stick_length_m);
        (p.pos + half, p.pos - half)
    }

    /// The TCP of `arm` at the current configuration.
    pub fn tcp(&self, arm: Arm) -> Vector3<f64> {
        fk(&self.q).arm(arm).tcp().pos
    }

    /// Distance from the TCP of `arm` to the stick's axis segment.
    pub fn tcp_to_stick_axis(&self, arm: Arm) -> f64 {
        self.point_to_stick_axis(&self.tcp(arm))
    }

    /// Distance from `p` to the stick's axis segment.
    pub fn point_to_stick_axis(&self, p: &Vector3<f64>) -> f64 {
        let (e1, e2) = self.stick_ends();
        world::collision::point_segment_distance(p, &e2, &e1)
    }

    /// Whether anything was inside the goal button's sensor at the last step's detection (rapier
    /// detects at the start of a step: the poses before it).
    pub fn goal_pressed(&self) -> bool {
        self.narrow_phase
            .intersection_pairs_with(self.goal)
            .any(|(_, _, hit)| hit)
    }

    /// From now on `arm`'s hand passes through the stick (its grasp phase began).
    pub fn open_hand(&mut self, arm: Arm) {
        if self.hand_open[arm as usize] {
            return;
        }
        self.hand_open[arm as usize] = true;
        for &h in &self.hand_colliders[arm as usize] {
            let c = &mut self.colliders[h];
            let g = c.collision_groups();
            c.set_collision_groups(InteractionGroups::new(
                g.memberships,
                g.filter & !G_STICK,
                InteractionTestMode::And,
            ));
        }
    }

    /// Welds the stick to `arm`'s hand where the two are now.
    pub fn attach(&mut self, arm: Arm) {
        self.open_hand(arm);
        let hand = *self.bodies[self.hands[arm as usize]].position();
        let stick = *self.bodies[self.stick].position();
        let joint = FixedJointBuilder::new()
            .local_frame1(hand.inverse() * stick)
            .local_frame2(DPose3::IDENTITY)
            .contacts_enabled(false);
        let h = self
            .impulse_joints
            .insert(self.hands[arm as usize], self.stick, joint, true);
        self.grasps[arm as usize] = Some(h);
    }

    /// |y·u|: the sine of the angle between `arm`'s fingers' closing axis y (the TCP's y) and
    /// the plane across the stick's axis u; 0 with the fingers across the stick.
    pub fn jaw_misalignment(&self, arm: Arm) -> f64 {
        let y = fk(&self.q).arm(arm).tcp().rot.column(1).into_owned();
        y.dot(&self.stick_pose().rot.column(0)).abs()
    }

    /// How far apart `arm`'s fingers must be to close on the stick: its round section of
    /// diameter 2r cut along the closing axis, 2r/√(1 − (y·u)²).
    pub fn stick_width_across_jaws(&self, arm: Arm) -> f64 {
        let s = self.jaw_misalignment(arm);
        2.0 * self.scene.stick_radius_m / (1.0 - s * s).max(0.0).sqrt()
    }

    /// The fingers of `arm`, welded to the stick by [`SimWorld::attach`], close on it: the stick
    /// turns until its axis lies in the pads' plane (across the closing axis y), about the
    /// point of its axis nearest the TCP, and the weld is made again there. A stick that lay
    /// on the table (`on_table`) turns about the vertical only, the table holding it flat; one
    /// in the air (a handover, once the other hand has let go) turns the least angle into the
    /// plane. Nothing turns where the plane leaves no such direction (a closing axis along the
    /// vertical over a lying stick, or along the stick), or with [`SimConfig::jaws_align`] off.
    pub fn close_jaws(&mut self, arm: Arm, on_table: bool) {
        let Some(h) = self.grasps[arm as usize] else {
            return;
        };
        if !self.cfg.jaws_align {
            return;
        }
        let hand = *self.bodies[self.hands[arm as usize]].position();
        let tcp = from_rapier(&hand);
        let y = tcp.rot.column(1).into_owned();
        let stick = self.stick_pose();
        let u = stick.rot.column(0).into_owned();
        let v = if on_table {
            y.cross(&Vector3::z())
        } else {
            u - y * y.dot(&u)
        };
        if v.norm() < 0.3 {
            return;
        }
        let mut u2 = v.normalize();
        if u2.dot(&u) < 0.0 {
            u2 = -u2;
        }
        let Some(turn) = Rotation3::rotation_between(&u, &u2) else {
            return;
        };
        let s = (tcp.pos - stick.pos).dot(&u);
        let pivot = stick.pos + u * s;
        let aligned = Pose {
            rot: turn.matrix() * stick.rot,
            pos: pivot - u2 * s,
        };
        let body = &mut self.bodies[self.stick];
        body.set_position(to_rapier(&aligned), true);
        body.set_linvel(DVec3::ZERO, true);
        body.set_angvel(DVec3::ZERO, true);
        self.impulse_joints.remove(h, true);
        self.grasps[arm as usize] = None;
        self.attach(arm);
    }

    /// Lets go of the stick with `arm`'s hand.
    pub fn release(&mut self, arm: Arm) {
        if let Some(h) = self.grasps[arm as usize].take() {
            self.impulse_joints.remove(h, true);
        }
    }

    /// The arm holding the stick, if one does.
    pub fn holder(&self) -> Option<Arm> {
        Arm::BOTH
            .into_iter()
            .find(|a| self.grasps[*a as usize].is_some())
    }

    /// How far the stick has slipped from where `arm`'s grasp welded it: (position in m,
    /// angle in rad) between the joint's two frames.
    pub fn grasp_slip(&self, arm: Arm) -> Option<(f64, f64)> {
        let h = self.grasps[arm as usize]?;
        let j = self.impulse_joints.get(h)?;
        let want = *self.bodies[self.hands[arm as usize]].position() * j.data.local_frame1;
        let got = *self.bodies[self.stick].position() * j.data.local_frame2;
        let d = want.inverse() * got;
        let rot: Matrix3<f64> = from_rapier(&d).rot;
        let angle = ((rot.trace() - 1.0) * 0.5).clamp(-1.0, 1.0).acos();
        Some((Vector3::from(d.translation).norm(), angle))
    }
}
