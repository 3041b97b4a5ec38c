//! Geometric constraint terms of the LGP program at phase ends (DESIGN.md §6), each a value
//! with its Jacobian with respect to one arm's 7 joints and the grasp parameter s.
//!
//! These are the building blocks the nonlinear program composes per step; every one is
//! checked against central differences in the tests below.

use nalgebra::{SMatrix, Vector3};
use world::kinematics::{Arm, RobotState};
use world::scene::Scene;

use crate::rows::{GRASP_EQ, GRASP_INEQ, TOUCH_EQ};

/// A vector-valued term: value (N) and Jacobian (N × C; by default C = 8: the arm's 7 joints,
/// then s).
#[derive(Debug, Clone, PartialEq)]
pub struct Term<const N: usize, const C: usize = 8> {
    pub value: SMatrix<f64, N, 1>,
    pub jac: SMatrix<f64, N, C>,
}

fn put_point_jacobian<const N: usize, const C: usize>(
    jac: &mut SMatrix<f64, N, C>,
    row: usize,
    robot: &RobotState,
    arm: Arm,
    p: &Vector3<f64>,
) {
    for (j, col) in robot.arm(arm).point_jacobian(7, p).iter().enumerate() {
        for k in 0..3 {
            jac[(row + k, j)] = col[k];
        }
    }
}

/// touch(arm): the TCP at the goal, h = p_tcp − goal (3 equalities).
pub fn touch(robot: &RobotState, arm: Arm, scene: &Scene) -> Term<TOUCH_EQ> {
    let p = robot.arm(arm).tcp().pos;
    let mut jac = SMatrix::<f64, 3, 8>::zeros();
    put_point_jacobian(&mut jac, 0, robot, arm, &p);
    Term {
        value: p - scene.goal(),
        jac,
    }
}

/// The point of a held stick at signed position `u` along its axis from the centre (end 1 at
/// +L/2), when the arm holds it at s: p = p_tcp + (u − s)·x_tcp.
pub fn held_stick_point(robot: &RobotState, arm: Arm, s_m: f64, u_m: f64) -> Term<3> {
    let tcp = robot.arm(arm).tcp();
    let x = tcp.rot.column(0).into_owned();
    let p = tcp.pos + x * (u_m - s_m);
    let mut jac = SMatrix::<f64, 3, 8>::zeros();
    put_point_jacobian(&mut jac, 0, robot, arm, &p);
    for k in 0..3 {
        jac[(k, 7)] = -x[k];
    }
    Term { value: p, jac }
}

/// touchStick(end): the held stick's end at the goal (3 equalities).
pub fn touch_stick(
    robot: &RobotState,
    arm: Arm,
    s_m: f64,
    end1: bool,
    scene: &Scene,
) -> Term<TOUCH_EQ> {
    let half = 0.5 * scene.stick_length_m;
    let mut t = held_stick_point(robot, arm, s_m, if end1 { half } else { -half });
    t.value -= scene.goal();
    t
}

/// grasp(arm) of the resting stick, as equalities (5) and inequalities (3, ≤ 0):
/// - eq 0–1: the TCP on the stick's axis (offsets across the axis in the table plane and in z);
/// - eq 2–3: the fingers' closing axis (TCP y) and the approach axis (TCP z) perpendicular to
///   the stick, so that TCP x runs along it;
/// - eq 4: the grasp parameter s equals the TCP's position along the stick (so the stick does
///   not jump when it starts to move with the hand);
/// - ineq 0–1: |s| ≤ L/2 − margin (the grasp lies on the stick);
/// - ineq 2: TCP x points towards end 1 (−x_tcp·u ≤ 0), so end 1 stays end 1 once held.
pub fn grasp(
    robot: &RobotState,
    arm: Arm,
    s_m: f64,
    scene: &Scene,
    margin_m: f64,
) -> (Term<GRASP_EQ>, Term<GRASP_INEQ>) {
    let tcp = robot.arm(arm).tcp();
    let st = robot.arm(arm);
    let (sy, cy) = scene.stick_yaw_rad.sin_cos();
    let u = Vector3::new(cy, sy, 0.0);
    let n1 = Vector3::new(-sy, cy, 0.0);
    let c = Vector3::new(
        scene.stick_xy_m[0],
        scene.stick_xy_m[1],
        scene.stick_radius_m,
    );
    let d = tcp.pos - c;
    let (x, y, z) = (
        tcp.rot.column(0).into_owned(),
        tcp.rot.column(1).into_owned(),
        tcp.rot.column(2).into_owned(),
    );
    let jp = st.point_jacobian(7, &tcp.pos);
    let jr = st.rot_jacobian(7);
    let mut eq = Term {
        value: SMatrix::<f64, 5, 1>::zeros(),
        jac: SMatrix::<f64, 5, 8>::zeros(),
    };
    eq.value[0] = n1.dot(&d);
    eq.value[1] = d.z;
    eq.value[2] = y.dot(&u);
    eq.value[3] = z.dot(&u);
    eq.value[4] = s_m - u.dot(&d);
    for j in 0..7 {
        eq.jac[(0, j)] = n1.dot(&jp[j]);
        eq.jac[(1, j)] = jp[j].z;
        // d(a·u)/dq_j for a frame axis a: (ω_j × a)·u = ω_j·(a × u).
        eq.jac[(2, j)] = jr[j].dot(&y.cross(&u));
        eq.jac[(3, j)] = jr[j].dot(&z.cross(&u));
        eq.jac[(4, j)] = -u.dot(&jp[j]);
    }
    eq.jac[(4, 7)] = 1.0;
    let half = 0.5 * scene.stick_length_m - margin_m;
    let mut ineq = Term {
        value: SMatrix::<f64, 3, 1>::zeros(),
        jac: SMatrix::<f64, 3, 8>::zeros(),
    };
    ineq.value[0] = s_m - half;
    ineq.value[1] = -s_m - half;
    ineq.value[2] = -x.dot(&u);
    ineq.jac[(0, 7)] = 1.0;
    ineq.jac[(1, 7)] = -1.0;
    for j in 0..7 {
        ineq.jac[(2, j)] = -jr[j].dot(&x.cross(&u));
    }
    (eq, ineq)
}

/// handover: arm `new` grasps the stick while arm `old` holds it at s_old; the new grasp is at
/// s_new along the stick. Columns of the Jacobians: new arm's 7 joints, old arm's 7 joints,
/// s_old, s_new. Equalities (5):
/// - eq 0–2: the new TCP at the stick's point s_new, p_new − (p_old + (s_new − s_old)·x_old);
/// - eq 3–4: the new fingers across the stick, y_new·x_old = z_new·x_old = 0;
///
/// inequalities (3, ≤ 0): |s_new| ≤ L/2 − margin, and the new TCP x along the stick's
/// end-1 direction (−x_new·x_old ≤ 0), so that end 1 stays end 1 after the switch.
pub fn handover(
    robot: &RobotState,
    new: Arm,
    old: Arm,
    s_old: f64,
    s_new: f64,
    scene: &Scene,
    margin_m: f64,
) -> (Term<GRASP_EQ, 16>, Term<GRASP_INEQ, 16>) {
    let (tn, to) = (robot.arm(new).tcp(), robot.arm(old).tcp());
    let hold = held_stick_point(robot, old, s_old, s_new);
    let xo = to.rot.column(0).into_owned();
    let (xn, yn, zn) = (
        tn.rot.column(0).into_owned(),
        tn.rot.column(1).into_owned(),
        tn.rot.column(2).into_owned(),
    );
    let jp_new = robot.arm(new).point_jacobian(7, &tn.pos);
    let (jr_new, jr_old) = (
        robot.arm(new).rot_jacobian(7),
        robot.arm(old).rot_jacobian(7),
    );
    let mut eq = Term {
        value: SMatrix::<f64, 5, 1>::zeros(),
        jac: SMatrix::<f64, 5, 16>::zeros(),
    };
    let d = tn.pos - hold.value;
    for k in 0..3 {
        eq.value[k] = d[k];
        for j in 0..7 {
            eq.jac[(k, j)] = jp_new[j][k];
            eq.jac[(k, 7 + j)] = -hold.jac[(k, j)];
        }
        eq.jac[(k, 14)] = -hold.jac[(k, 7)];
        eq.jac[(k, 15)] = -xo[k];
    }
    eq.value[3] = yn.dot(&xo);
    eq.value[4] = zn.dot(&xo);
    for j in 0..7 {
        // d(a·b)/dq for frame axes a (new arm) and b (old arm): ω_new × a · b and a · ω_old × b.
        eq.jac[(3, j)] = jr_new[j].dot(&yn.cross(&xo));
        eq.jac[(4, j)] = jr_new[j].dot(&zn.cross(&xo));
        eq.jac[(3, 7 + j)] = jr_old[j].dot(&xo.cross(&yn));
        eq.jac[(4, 7 + j)] = jr_old[j].dot(&xo.cross(&zn));
    }
    let half = 0.5 * scene.stick_length_m - margin_m;
    let mut ineq = Term {
        value: SMatrix::<f64, 3, 1>::zeros(),
        jac: SMatrix::<f64, 3, 16>::zeros(),
    };
    ineq.value[0] = s_new - half;
    ineq.value[1] = -s_new - half;
    ineq.value[2] = -xn.dot(&xo);
    ineq.jac[(0, 15)] = 1.0;
    ineq.jac[(1, 15)] = -1.0;
    for j in 0..7 {
        ineq.jac[(2, j)] = -jr_new[j].dot(&xn.cross(&xo));
        ineq.jac[(2, 7 + j)] = -jr_old[j].dot(&xo.cross(&xn));
    }
    (eq, ineq)
}

#[cfg(test)]
mod tests {
    use super::*;
    use world::kinematics::{DOF, fk, q_home};

    fn scene() -> Scene {
        Scene::new([0.3, 0.6], [-0.1, 0.3], 0.7, 0.45)
    }

    /// Central differences of a term over the arm's joints and s.
    fn check<const N: usize>(f: impl Fn(&[f64; DOF], f64) -> Term<N>, arm: Arm) {
        let mut q = q_home();
        for (j, v) in q.iter_mut().enumerate() {
            *v += 0.2 * ((j as f64) * 1.3).sin();
        }
        let s = 0.07;
        let t = f(&q, s);
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        for j in 0..8 {
            let (plus, minus) = if j < 7 {
                let (mut qp, mut qm) = (q, q);
                qp[arm.offset() + j] += eps;
                qm[arm.offset() + j] -= eps;
                (f(&qp, s), f(&qm, s))
            } else {
                (f(&q, s + eps), f(&q, s - eps))
            };
            let fd = (plus.value - minus.value) / (2.0 * eps);
            worst = worst.max((fd - t.jac.column(j)).abs().max());
        }
        assert!(worst < 1e-6, "largest Jacobian error {worst:e}");
    }

    #[test]
    fn every_term_jacobian_matches_central_differences() {
        let sc = scene();
        for arm in Arm::BOTH {
            check(|q, _| touch(&fk(q), arm, &sc), arm);
            check(|q, s| held_stick_point(&fk(q), arm, s, 0.1), arm);
            check(|q, s| touch_stick(&fk(q), arm, s, true, &sc), arm);
            check(|q, s| touch_stick(&fk(q), arm, s, false, &sc), arm);
            check(|q, s| grasp(&fk(q), arm, s, &sc, 0.03).0, arm);
            check(|q, s| grasp(&fk(q), arm, s, &sc, 0.03).1, arm);
        }
    }

    /// Central differences of the handover terms over both arms' joints and both s.
    fn check_handover(eq: bool, new: Arm) {
        let sc = scene();
        let old = if new == Arm::Left {
            Arm::Right
        } else {
            Arm::Left
        };
        let mut q = q_home();
        for (j, v) in q.iter_mut().enumerate() {
            *v += 0.3 * ((j as f64) * 0.7 + 0.2).sin();
        }
        let (so, sn) = (0.06, -0.08);
        let f = |q: &[f64; DOF], so: f64, sn: f64| {
            let (e, i) = handover(&fk(q), new, old, so, sn, &sc, 0.03);
            if eq {
                e.value.as_slice().to_vec()
            } else {
                i.value.as_slice().to_vec()
            }
        };
        let (e, i) = handover(&fk(&q), new, old, so, sn, &sc, 0.03);
        let jac: Vec<Vec<f64>> = if eq {
            (0..16)
                .map(|c| e.jac.column(c).iter().copied().collect())
                .collect()
        } else {
            (0..16)
                .map(|c| i.jac.column(c).iter().copied().collect())
                .collect()
        };
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        for c in 0..16 {
            let (mut qp, mut qm, mut sp, mut sm) = (q, q, (so, sn), (so, sn));
            match c {
                0..7 => {
                    qp[new.offset() + c] += eps;
                    qm[new.offset() + c] -= eps;
                }
                7..14 => {
                    qp[old.offset() + c - 7] += eps;
                    qm[old.offset() + c - 7] -= eps;
                }
                14 => {
                    sp.0 += eps;
                    sm.0 -= eps;
                }
                _ => {
                    sp.1 += eps;
                    sm.1 -= eps;
                }
            }
            let (a, b) = (f(&qp, sp.0, sp.1), f(&qm, sm.0, sm.1));
            for r in 0..a.len() {
                worst = worst.max(((a[r] - b[r]) / (2.0 * eps) - jac[c][r]).abs());
            }
        }
        assert!(
            worst < 1e-6,
            "handover (eq {eq}, new {new:?}): largest Jacobian error {worst:e}"
        );
    }

    #[test]
    fn handover_jacobians_match_central_differences() {
        for new in Arm::BOTH {
            check_handover(true, new);
            check_handover(false, new);
        }
    }

    #[test]
    fn held_stick_ends_agree_with_the_world_model() {
        let robot = fk(&q_home());
        let sc = scene();
        let held = world::StickPose::Held {
            arm: Arm::Right,
            s_m: 0.05,
            roll_rad: 0.2,
        };
        let (e1, e2) = held.ends(&robot, &sc);
        let half = 0.5 * sc.stick_length_m;
        assert!((held_stick_point(&robot, Arm::Right, 0.05, half).value - e1).norm() < 1e-12);
        assert!((held_stick_point(&robot, Arm::Right, 0.05, -half).value - e2).norm() < 1e-12);
    }
}
