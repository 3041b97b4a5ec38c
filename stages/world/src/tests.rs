//! Correctness of the world model: kinematics against a second formulation and a hand
//! computation, every Jacobian and distance gradient against central finite differences, and
//! the renderer against analytic depths.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::collision::{Body, CollisionWorld};
use crate::features::phi;
use crate::kinematics::{Arm, DOF, all_jacobians, arm_fk, fk, q_home, q_limits, urdf};
use crate::render::{Camera, ray_capsule, render};
use crate::scene::{Scene, StickPose};

fn random_q(rng: &mut ChaCha8Rng) -> [f64; DOF] {
    let (lo, hi) = q_limits();
    let mut q = [0.0; DOF];
    for i in 0..DOF {
        q[i] = lo[i] + (hi[i] - lo[i]) * rng.random::<f64>();
    }
    q
}

fn scene() -> Scene {
    Scene::new([0.3, 0.5], [-0.2, 0.25], 0.4, 0.5)
}

#[test]
fn tcp_matches_the_urdf_formulation_for_random_q() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut worst: f64 = 0.0;
    for _ in 0..1000 {
        let q = random_q(&mut rng);
        for arm in Arm::BOTH {
            let a = arm_fk(arm, &q[arm.offset()..arm.offset() + 7]);
            let b = urdf::tcp(arm, &q[arm.offset()..arm.offset() + 7]);
            worst = worst
                .max((a.tcp().pos - b.pos).norm())
                .max((a.tcp().rot - b.rot).abs().max());
        }
    }
    assert!(worst < 1e-9, "largest TCP difference {worst:e}");
}

#[test]
fn tcp_at_zero_is_the_hand_computed_pose() {
    // q = 0: the arm stands straight up; joint 7's frame is at base (0.088, 0, 0.333 + 0.316 +
    // 0.384) with z pointing down, so the TCP is 0.2105 m below it. The left base sits at
    // (−0.4, −0.3, 0) turned +90° about z: base x is world y, base y is world −x.
    let s = arm_fk(Arm::Left, &[0.0; 7]);
    let expected = Vector3::new(-0.4, -0.3 + 0.088, 0.333 + 0.316 + 0.384 - 0.2105);
    assert!((s.tcp().pos - expected).norm() < 1e-12, "{:?}", s.tcp().pos);
    assert!((s.tcp().rot.column(2) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    // The hand's −45° turn: joint 7's x is base x (world +y); TCP x is that turned by −45°
    // about the downward z, i.e. +45° about world z.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    assert!(
        (s.tcp().rot.column(0) - Vector3::new(-h, h, 0.0)).norm() < 1e-12,
        "{:?}",
        s.tcp().rot.column(0)
    );
}

#[test]
fn every_jacobian_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let eps = 1e-6;
    let mut worst: f64 = 0.0;
    for _ in 0..50 {
        let q = random_q(&mut rng);
        let s = fk(&q);
        let jac = all_jacobians(&s);
        let (_, jphi) = phi(&s);
        for j in 0..DOF {
            let (mut qp, mut qm) = (q, q);
            qp[j] += eps;
            qm[j] -= eps;
            let (sp, sm) = (fk(&qp), fk(&qm));
            let arm = j / 7;
            for k in 0..8 {
                let fd = (sp.arms[arm].frames[k].pos - sm.arms[arm].frames[k].pos) / (2.0 * eps);
                worst = worst.max((fd - jac.pos[arm][k][j % 7]).norm());
                // Angular velocity from the rotation difference: (R⁺ − R⁻)/2ε · Rᵀ = [ω]×.
                let dr = (sp.arms[arm].frames[k].rot - sm.arms[arm].frames[k].rot) / (2.0 * eps);
                let w = dr * s.arms[arm].frames[k].rot.transpose();
                let omega = Vector3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
                worst = worst.max((omega - jac.rot[arm][k][j % 7]).norm());
            }
            let fd_phi = (phi(&sp).0 - phi(&sm).0) / (2.0 * eps);
            worst = worst.max((fd_phi - jphi.column(j)).abs().max());
            // The other arm's frames do not move (its Jacobian holds no column for joint j).
            let other = 1 - arm;
            for k in 0..8 {
                let (fp, fm) = (&sp.arms[other].frames[k], &sm.arms[other].frames[k]);
                let moved = (fp.pos - fm.pos).norm() + (fp.rot - fm.rot).norm();
                assert_eq!(moved, 0.0, "joint {j} moves frame {k} of the other arm");
            }
        }
    }
    assert!(worst < 1e-6, "largest Jacobian error {worst:e}");
}

#[test]
fn distance_gradients_match_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let sc = scene();
    let eps = 1e-6;
    let mut checked = 0usize;
    let mut worst: f64 = 0.0;
    for trial in 0..200 {
        let q = random_q(&mut rng);
        let stick = if trial % 2 == 0 {
            sc.stick_resting()
        } else {
            StickPose::Held {
                arm: if trial % 4 == 1 {
                    Arm::Left
                } else {
                    Arm::Right
                },
                s_m: 0.1 * rng.random::<f64>(),
                roll_rad: 0.3,
            }
        };
        let s = fk(&q);
        let world = CollisionWorld::new(&sc, &s, stick);
        let base = world.distances(10.0);
        let eval = |q: &[f64; DOF], stick: StickPose| {
            let s = fk(q);
            CollisionWorld::new(&sc, &s, stick).distances(10.0)
        };
        let g_shift = |st: StickPose, ds: f64| match st {
            StickPose::Held { arm, s_m, roll_rad } => StickPose::Held {
                arm,
                s_m: s_m + ds,
                roll_rad,
            },
            other => other,
        };
        let find = |v: &[crate::collision::PairDistance], a: Body, b: Body| {
            v.iter()
                .find(|p| p.a == a && p.b == b)
                .map(|p| p.distance_m)
        };
        for (j, dim) in (0..DOF + 1).map(|j| (j, j)) {
            let (plus, minus) = if dim < DOF {
                let (mut qp, mut qm) = (q, q);
                qp[j] += eps;
                qm[j] -= eps;
                (eval(&qp, stick), eval(&qm, stick))
            } else {
                (
                    eval(&q, g_shift(stick, eps)),
                    eval(&q, g_shift(stick, -eps)),
                )
            };
            for pd in &base {
                // Only where the distance is smooth: well-separated, unique closest points.
                if pd.distance_m < 0.01 || (pd.point_a - pd.point_b).norm() < 0.02 {
                    continue;
                }
                let (Some(dp), Some(dm)) = (find(&plus, pd.a, pd.b), find(&minus, pd.a, pd.b))
                else {
                    continue;
                };
                let fd = (dp - dm) / (2.0 * eps);
                let an = if dim < DOF {
                    pd.grad_q[j]
                } else {
                    pd.grad_g[0]
                };
                let err = (fd - an).abs();
                // A kink (closest point switching end points) shows up as a large FD error
                // at exactly one of the two sides; skip pairs whose one-sided slopes disagree.
                let fwd = (dp - pd.distance_m) / eps;
                let bwd = (pd.distance_m - dm) / eps;
                if (fwd - bwd).abs() > 1e-3 {
                    continue;
                }
                worst = worst.max(err);
                checked += 1;
            }
        }
    }
    assert!(checked > 10_000, "only {checked} gradient entries checked");
    assert!(worst < 1e-5, "largest distance-gradient error {worst:e}");
}

#[test]
fn held_stick_moves_with_the_hand_and_is_exempt_from_it() {
    let q = q_home();
    let s = fk(&q);
    let sc = scene();
    let held = StickPose::Held {
        arm: Arm::Left,
        s_m: 0.0,
        roll_rad: 0.0,
    };
    let (e1, e2) = held.ends(&s, &sc);
    assert!((0.5 * (e1 + e2) - s.arm(Arm::Left).tcp().pos).norm() < 1e-12);
    let d = CollisionWorld::new(&sc, &s, held).distances(1.0);
    assert!(!d.iter().any(|p| matches!(
        (p.a, p.b),
        (
            Body::Link {
                arm: Arm::Left,
                group: 9 | 10
            },
            Body::Stick
        )
    )));
}

#[test]
fn home_pose_is_collision_free_with_the_stick_on_the_table() {
    let s = fk(&q_home());
    let sc = scene();
    let d = CollisionWorld::new(&sc, &s, sc.stick_resting()).distances(0.05);
    let bad: Vec<String> = d
        .iter()
        .filter(|p| p.distance_m < 0.0)
        .map(|p| format!("{:?}-{:?}: {:.3}", p.a, p.b, p.distance_m))
        .collect();
    assert!(bad.is_empty(), "{bad:?}");
}

#[test]
fn bare_table_pixels_have_the_analytic_depth() {
    let cam = Camera::new(64, 64);
    let sc = scene();
    let s = fk(&q_home());
    let img = render(&cam, &sc, &s, &sc.stick_resting());
    let capsules = crate::collision::arm_capsules(&s);
    let mut checked = 0;
    for row in 0..64 {
        for col in 0..64 {
            let d = cam.ray(col, row);
            // Depth of the table plane z = 0 along the optical axis: solve o_z + t d_z = 0.
            let t = -cam.pos.z / d.z;
            let p = cam.pos + t * d;
            let i = row * 64 + col;
            let on_table = p.x.abs() < 1.15 && p.y.abs() < 0.9;
            // A bare-table pixel: the ray meets no arm capsule, no stick and no button.
            let arm_hit = capsules
                .iter()
                .any(|c| ray_capsule(&cam.pos, &d, &c.a, &c.b, c.radius_m).is_some());
            if on_table && !arm_hit && img.stick[i] == 0 && img.goal[i] == 0 {
                assert!(
                    ((img.depth_m[i] as f64) - t).abs() < 1e-3,
                    "pixel ({col}, {row}): {} vs {t}",
                    img.depth_m[i]
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 1500, "only {checked} table pixels");
    // The camera looks down and forwards: the centre pixel sees the table at z = 0 about
    // 1.4/0.866 m away (depth = distance along the axis).
    let centre_t = -cam.pos.z / cam.ray(32, 32).z;
    assert!((centre_t - 1.4 / 0.866).abs() < 0.01, "{centre_t}");
}

#[test]
fn masks_are_consistent_and_amodal() {
    let cam = Camera::new(64, 64);
    let sc = scene();
    let s = fk(&q_home());
    let img = render(&cam, &sc, &s, &sc.stick_resting());
    let count = |m: &[u8]| m.iter().filter(|v| **v == 1).count();
    assert!(count(&img.stick) > 20 && count(&img.stick_end1) > 0 && count(&img.stick_end2) > 0);
    for i in 0..img.stick.len() {
        assert!(
            !(img.stick_end1[i] == 1 && img.stick_end2[i] == 1),
            "ends overlap at {i}"
        );
        assert!(img.stick_end1[i] <= img.stick[i] && img.stick_end2[i] <= img.stick[i]);
    }
    // Put the goal right behind an arm capsule, as seen from the camera: the left arm reaches
    // forward so that its forearm is in view, and the goal goes where the ray through the
    // forearm's middle meets the button's top.
    let mut q = q_home();
    q[..7].copy_from_slice(&[-0.5, 0.6, 0.0, -1.6, 0.0, 2.2, -0.5]);
    let s = fk(&q);
    let capsules = crate::collision::arm_capsules(&s);
    let forearm = capsules
        .iter()
        .find(|c| c.name() == "link5" && matches!(c.body, Body::Link { arm: Arm::Left, .. }))
        .unwrap();
    let m = 0.5 * (forearm.a + forearm.b);
    let (mu, mv, _) = cam.project(&m);
    assert!(
        (4.0..60.0).contains(&mu) && (4.0..60.0).contains(&mv),
        "forearm in view: ({mu}, {mv})"
    );
    let dir = (m - cam.pos).normalize();
    let t = (0.02 - cam.pos.z) / dir.z;
    let hit = cam.pos + t * dir;
    let hidden = Scene::new([hit.x, hit.y], [0.6, 0.4], 0.0, 0.4);
    let img = render(&cam, &hidden, &s, &hidden.stick_resting());
    let (u, v, _) = cam.project(&hidden.goal());
    let i = (v as usize) * 64 + u as usize;
    assert_eq!(
        img.goal[i],
        1,
        "the goal is in its mask (pixel {u:.1}, {v:.1}; goal {:?})",
        hidden.goal()
    );
    let goal_depth = cam.project(&hidden.goal()).2;
    assert!(
        (img.depth_m[i] as f64) < goal_depth - 0.2,
        "the arm occludes it: depth {} vs goal {goal_depth}",
        img.depth_m[i]
    );
}

#[test]
fn action_object_images_stack_depth_and_the_objects_masks() {
    let cam = Camera::new(32, 24);
    let sc = scene();
    let img = render(&cam, &sc, &fk(&q_home()), &sc.stick_resting());
    let n = 32 * 24;
    let touch_stick = img.action_object_image(&["stick_end1", "goal"]).unwrap();
    assert_eq!(touch_stick.len(), 3 * n);
    assert_eq!(&touch_stick[..n], &img.depth_m[..]);
    assert!(
        touch_stick[n..2 * n]
            .iter()
            .zip(&img.stick_end1)
            .all(|(a, b)| *a == f32::from(*b))
    );
    assert!(
        touch_stick[2 * n..]
            .iter()
            .zip(&img.goal)
            .all(|(a, b)| *a == f32::from(*b))
    );
    let touch = img.action_object_image(&["goal"]).unwrap();
    assert!(
        touch[2 * n..].iter().all(|v| *v == 0.0),
        "the unused slot is zero"
    );
    assert!(
        img.action_object_image(&["table"])
            .unwrap_err()
            .contains("unknown object `table`")
    );
    assert!(img.action_object_image(&["goal", "stick", "goal"]).is_err());
}

/// Why joint 6's range is the paper's robot model's [0.5, 3.0] rad (rai's `panda.g`) and not
/// the FCI's [−0.0175, 3.7525]: at q6 = 0 and q6 = π joint 5's and joint 7's axes align, so
/// the two joints turn the hand alike (a wrist singularity of the joint parametrisation), and
/// the FCI range contains π (LGP paths reached 3.12 with it). Over random configurations of
/// the other joints, the range's ends keep the axes at least 0.14 rad from aligned.
#[test]
fn joint_6_range_keeps_the_wrist_off_its_singularities() {
    use crate::kinematics::{Q_MAX, Q_MIN, fk, q_home};
    let (lo, hi) = (Q_MIN[5], Q_MAX[5]);
    assert_eq!((lo, hi), (0.5, 3.0));
    let mut rng = crate::rng::SplitMix64::new(9);
    let alignment = |q: &[f64; 14]| {
        let arm = &fk(q).arms[0];
        arm.axes[4].dot(&arm.axes[6]).abs()
    };
    for _ in 0..200 {
        let mut q = q_home();
        for j in [0, 1, 2, 3, 4, 6] {
            q[j] += (rng.uniform() - 0.5) * 1.0;
        }
        for q6 in [lo, hi] {
            q[5] = q6;
            let a = alignment(&q);
            assert!(a <= (0.14f64).cos(), "q6 {q6}: |z5·z7| = {a}");
        }
        for q6 in [0.0, std::f64::consts::PI] {
            q[5] = q6;
            let a = alignment(&q);
            assert!(a > 1.0 - 1e-9, "q6 {q6}: |z5·z7| = {a}");
        }
    }
}

/// Claimed: a point's distance to a segment is to its nearest interior point when it projects
/// inside, to the nearer end beyond either end, and to the point for a segment of no length.
#[test]
fn a_points_distance_to_a_segment_clamps_at_its_ends() {
    use crate::collision::point_segment_distance as dist;
    let (a, b) = (Vector3::new(0.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0));
    let cases = [
        (Vector3::new(0.3, 0.4, 0.0), 0.4),
        (Vector3::new(1.3, 0.4, 0.0), 0.5),
        (Vector3::new(-0.3, 0.0, 0.4), 0.5),
    ];
    for (p, want) in cases {
        let got = dist(&p, &a, &b);
        assert!((got - want).abs() < 1e-12, "{p:?}: {got} against {want}");
        assert!(
            (dist(&p, &b, &a) - want).abs() < 1e-12,
            "{p:?}, ends swapped"
        );
    }
    assert!((dist(&Vector3::new(0.0, 3.0, 4.0), &a, &a) - 5.0).abs() < 1e-12);
}
