use nalgebra::Vector3;
use world::kinematics::Pose;

use crate::physics::{SimConfig, SimWorld, from_rapier, to_rapier};

fn scene() -> world::Scene {
    world::Scene::new([0.3, 0.5], [-0.2, 0.4], 0.3, 0.6)
}

/// Claimed: a pose survives the trip to rapier and back (rotation and translation to 1e-12),
/// and a known rotation arrives as rapier's own quaternion for it.
#[test]
fn poses_convert_both_ways() {
    let quarter = Pose {
        rot: *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5).matrix(),
        pos: Vector3::new(1.0, 2.0, 3.0),
    };
    let r = to_rapier(&quarter);
    let want = rapier3d_f64::glamx::DQuat::from_rotation_z(0.5);
    assert!(
        r.rotation.abs_diff_eq(want, 1e-12) || r.rotation.abs_diff_eq(-want, 1e-12),
        "{:?} against {want:?}",
        r.rotation
    );
    assert_eq!(
        r.translation,
        rapier3d_f64::glamx::DVec3::new(1.0, 2.0, 3.0)
    );
    let rot = *nalgebra::Rotation3::from_euler_angles(0.3, -1.1, 2.0).matrix();
    let p = Pose {
        rot,
        pos: Vector3::new(0.1, -0.4, 0.9),
    };
    let back = from_rapier(&to_rapier(&p));
    assert!((back.rot - p.rot).abs().max() < 1e-12);
    assert!((back.pos - p.pos).abs().max() < 1e-12);
}

/// Claimed: left alone with the arms at home, the stick stays where the scene put it (it rests
/// on the table, it does not sink, fall or drift), and nothing presses the goal.
#[test]
fn a_resting_stick_stays_put() {
    let s = scene();
    let q = world::q_home();
    let mut w = SimWorld::new(&s, &q, SimConfig::default());
    let start = w.stick_pose();
    for _ in 0..50 {
        w.step(&q);
    }
    let end = w.stick_pose();
    assert!(
        (end.pos - start.pos).norm() < 2e-3,
        "the stick moved from {:?} to {:?}",
        start.pos,
        end.pos
    );
    assert!(!w.goal_pressed());
    assert!(w.stick_moved_m() < 2e-3, "moved {}", w.stick_moved_m());
}

/// Claimed: a stick welded to a hand follows the hand (the grasp holds while the arm moves;
/// `stick_moved_m` says how far it was carried in the plane), and falls back to the table
/// when let go.
#[test]
fn a_grasped_stick_moves_with_the_hand_and_falls_when_released() {
    let stick = [-0.3, 0.3];
    let s = world::Scene::new([0.5, 0.6], stick, 0.0, 0.4);
    let mut q = world::q_home();
    let mut w = SimWorld::new(&s, &q, SimConfig::default());
    // Down onto the stick's axis with an open hand, grasp, then up and sideways.
    w.open_hand(world::Arm::Left);
    let on = Vector3::new(stick[0], stick[1], s.stick_radius_m);
    for _ in 0..60 {
        tcp_step(&mut q, &on, 0.02);
        w.step(&q);
    }
    w.attach(world::Arm::Left);
    let rel = |w: &SimWorld, q: &[f64; world::DOF]| {
        let h = *world::fk(q).arm(world::Arm::Left).tcp();
        h.rot.transpose() * (w.stick_pose().pos - h.pos)
    };
    let rel0 = rel(&w, &q);
    let up = Vector3::new(stick[0] + 0.15, stick[1] - 0.1, 0.3);
    for _ in 0..60 {
        tcp_step(&mut q, &up, 0.02);
        w.step(&q);
    }
    let slip = (rel(&w, &q) - rel0).norm();
    assert!(slip < 5e-3, "the stick slipped {slip:.4} m in the hand");
    let (joint_slip, _) = w.grasp_slip(world::Arm::Left).unwrap();
    assert!(
        joint_slip < 5e-3,
        "the grasp joint is {joint_slip:.4} m apart"
    );
    // Grasped at its centre, the stick's centre moved in the plane as the TCP did.
    let tcp = world::fk(&q).arm(world::Arm::Left).tcp().pos;
    let carried = (tcp.x - stick[0]).hypot(tcp.y - stick[1]);
    assert!(
        carried > 0.1,
        "the TCP moved only {carried:.3} m in the plane"
    );
    let moved = w.stick_moved_m();
    assert!(
        (moved - carried).abs() < 1e-2,
        "the TCP moved {carried:.3} m in the plane, the stick's centre {moved:.3} m"
    );
    let z_held = w.stick_pose().pos.z;
    assert!(z_held > 0.2, "the held stick is at z = {z_held}");
    w.release(world::Arm::Left);
    for _ in 0..30 {
        w.step(&q);
    }
    let z = w.stick_pose().pos.z;
    assert!(
        z < 0.05,
        "released at z = {z_held}, the stick is at z = {z}"
    );
}

/// The left hand's fingers' closing axis (its TCP's y) at `q`.
fn left_fingers_axis(q: &[f64; world::DOF]) -> Vector3<f64> {
    world::fk(q)
        .arm(world::Arm::Left)
        .tcp()
        .rot
        .column(1)
        .into_owned()
}

/// A damped least-squares step of the left arm's TCP towards `target`, at most `max_m`.
fn tcp_step(q: &mut [f64; world::DOF], target: &Vector3<f64>, max_m: f64) {
    let arm = world::fk(q).arm(world::Arm::Left).clone();
    let tcp = arm.tcp().pos;
    let mut e = target - tcp;
    if e.norm() > max_m {
        e *= max_m / e.norm();
    }
    let cols = arm.frame_jacobian(7);
    let jm = nalgebra::SMatrix::<f64, 3, 7>::from_columns(&cols);
    let dq = jm.transpose()
        * (jm * jm.transpose() + nalgebra::Matrix3::identity() * 1e-4)
            .try_inverse()
            .unwrap()
        * e;
    for k in 0..7 {
        q[k] += dq[k];
    }
}

/// Brings the left TCP from home down to `target` in 2 cm steps; returns whether the goal
/// sensor saw anything on the way and the world.
fn lower_onto(s: &world::Scene, target: Vector3<f64>) -> (bool, SimWorld) {
    let mut q = world::q_home();
    let mut w = SimWorld::new(s, &q, SimConfig::default());
    let mut pressed = false;
    for _ in 0..80 {
        tcp_step(&mut q, &target, 0.02);
        w.step(&q);
        pressed |= w.goal_pressed();
    }
    let tcp = world::fk(&q).arm(world::Arm::Left).tcp().pos;
    assert!((tcp - target).norm() < 1e-3, "the TCP got to {tcp:?} only");
    (pressed, w)
}

/// Claimed: the goal sensor sees a TCP brought onto the button (a kinematic body against a
/// fixed sensor), and does not see one brought 10 cm beside it.
#[test]
fn the_button_senses_a_tcp_on_it_and_not_beside_it() {
    let goal = [-0.3, 0.3];
    let s = world::Scene::new(goal, [0.5, 0.6], 0.0, 0.4);
    let on = s.goal();
    let (pressed, _) = lower_onto(&s, on);
    assert!(
        pressed,
        "the TCP at the goal {on:?} did not press the button"
    );
    let beside = on + Vector3::new(0.1, 0.0, 0.0);
    let (pressed, _) = lower_onto(&s, beside);
    assert!(!pressed, "the TCP 10 cm beside the goal pressed the button");
}

/// Claimed: a hand swept sideways through the resting stick pushes it (the arms are
/// kinematic bodies that move, not teleport, and collide with the stick), but an open hand
/// (a grasp phase's) passes through it and leaves it where it lies.
#[test]
fn a_closed_hand_pushes_the_stick_and_an_open_one_passes_through() {
    let stick = [-0.3, 0.3];
    // Across the sweep: the stick's axis along y, the hand moving along x.
    let s = world::Scene::new([0.5, 0.6], stick, std::f64::consts::FRAC_PI_2, 0.4);
    // The TCP at the table top: the fingers' capsule (3.5 cm behind the TCP, radius 1.2 cm)
    // then spans the stick's height.
    let start = Vector3::new(stick[0] - 0.15, stick[1], 0.0);
    let end = Vector3::new(stick[0] + 0.15, stick[1], 0.0);
    let sweep = |open: bool| {
        let mut q = world::q_home();
        for _ in 0..80 {
            tcp_step(&mut q, &start, 0.05);
        }
        let mut w = SimWorld::new(&s, &q, SimConfig::default());
        if open {
            w.open_hand(world::Arm::Left);
        }
        let rest = w.stick_pose().pos;
        for _ in 0..40 {
            tcp_step(&mut q, &end, 0.01);
            w.step(&q);
        }
        (w.stick_pose().pos - rest).norm()
    };
    let moved = sweep(false);
    assert!(
        moved > 0.05,
        "the hand went through the stick: it moved {moved:.4} m"
    );
    let moved = sweep(true);
    assert!(moved < 2e-3, "the open hand moved the stick {moved:.4} m");
}

/// Claimed: closing the jaws on a stick lying at an angle to them turns it, flat on the table,
/// until its axis lies across the closing axis y, about the axis point nearest the TCP, end 1
/// staying end 1; the turned stick then moves with the hand; with `jaws_align` off it stays.
#[test]
fn closing_jaws_turn_a_lying_stick_into_the_fingers_plane() {
    let stick = [-0.3, 0.3];
    for align in [true, false] {
        let s = world::Scene::new([0.5, 0.6], stick, 0.9, 0.4);
        let mut q = world::q_home();
        let cfg = SimConfig {
            jaws_align: align,
            ..SimConfig::default()
        };
        let mut w = SimWorld::new(&s, &q, cfg);
        w.open_hand(world::Arm::Left);
        let on = Vector3::new(stick[0], stick[1], s.stick_radius_m);
        for _ in 0..60 {
            tcp_step(&mut q, &on, 0.02);
            w.step(&q);
        }
        let before = w.stick_pose();
        let off = w.jaw_misalignment(world::Arm::Left);
        assert!(
            off > 0.3,
            "the test needs a stick well off across the fingers: {off}"
        );
        let tcp = w.tcp(world::Arm::Left);
        let u = before.rot.column(0).into_owned();
        let nearest = |p: &Pose| {
            let u = p.rot.column(0).into_owned();
            p.pos + u * (tcp - p.pos).dot(&u)
        };
        let pivot = nearest(&before);
        w.attach(world::Arm::Left);
        w.close_jaws(world::Arm::Left, true);
        let after = w.stick_pose();
        let u2 = after.rot.column(0).into_owned();
        if align {
            let y = left_fingers_axis(&q);
            assert!(
                u2.dot(&y).abs() < 1e-9,
                "y·u = {} after closing",
                u2.dot(&y)
            );
            assert!(u2.z.abs() < 1e-9, "the turned stick is not flat: {u2:?}");
            assert!(u2.dot(&u) > 0.0, "end 1 became end 2");
            assert!((after.pos.z - before.pos.z).abs() < 1e-9);
            let moved = (nearest(&after) - pivot).norm();
            assert!(moved < 1e-9, "the grasp point moved {moved} m");
            assert!(w.jaw_misalignment(world::Arm::Left) < 1e-9);
        } else {
            assert!((after.rot - before.rot).abs().max() < 1e-12);
            assert!((after.pos - before.pos).norm() < 1e-12);
        }
        let up = Vector3::new(stick[0] + 0.1, stick[1] - 0.1, 0.3);
        for _ in 0..40 {
            tcp_step(&mut q, &up, 0.02);
            w.step(&q);
        }
        let (slip, angle) = w.grasp_slip(world::Arm::Left).unwrap();
        assert!(
            slip < 5e-3 && angle < 0.05,
            "align {align}: slipped {slip} m, {angle} rad"
        );
    }
}

/// Claimed: a grasp closes with the stick across the fingers and fails, naming the fingers'
/// angle, with the stick along them (its section along the closing axis wider than the hand
/// opens), the TCP on the axis in both.
#[test]
fn a_grasp_closes_only_where_the_stick_fits_between_the_fingers() {
    use schemas::skeletons::ActionId;
    let stick = [-0.3, 0.3];
    let descend = |yaw: f64| {
        let s = world::Scene::new([0.5, 0.6], stick, yaw, 0.4);
        let mut q = world::q_home();
        let mut e = crate::replay::Episode::new(
            &s,
            &[ActionId::GraspL, ActionId::TouchStickEnd1],
            &q,
            SimConfig::default(),
            None,
        )
        .unwrap();
        let on = Vector3::new(stick[0], stick[1], s.stick_radius_m);
        for _ in 0..60 {
            tcp_step(&mut q, &on, 0.02);
            e.step(&q).unwrap();
        }
        (e, q)
    };
    let (_, q) = descend(0.0);
    let y = left_fingers_axis(&q);
    let along = y.y.atan2(y.x);
    let crit = crate::replay::Criteria::default();
    let (mut e, _) = descend(along);
    assert!(e.world.tcp_to_stick_axis(world::Arm::Left) < crit.grasp_reach_m);
    let out = e.end_phase(&crit).expect("a grasp along the fingers fails");
    assert!(
        out.failure.contains("fingers are") && out.failure.contains("wide along them"),
        "{}",
        out.failure
    );
    let (mut e, _) = descend(along + std::f64::consts::FRAC_PI_2);
    assert!(
        e.end_phase(&crit).is_none(),
        "a grasp across the fingers closes and the next phase begins"
    );
    assert_eq!(e.world.holder(), Some(world::Arm::Left));
}
