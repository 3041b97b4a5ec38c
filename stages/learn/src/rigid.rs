//! A held stick as a rigid body (`train.target_rigid`): where the hands have carried it by the
//! switch into a phase, and where a touch with it must put the holding hand.
//!
//! Ω reads the stick where it lies in the initial image. Once a hand holds it, the stick moves
//! with that hand, so its points at the switch into phase k are Ω's moved by the holders'
//! motions over the phases before ([`carry`], in the table plane: position and yaw of each
//! holder's TCP). A touch with the held stick then has a target with no free parameters: the
//! holding hand's pose at the switch turned about the vertical by θ and moved so that the
//! stick's end lands on the goal ([`touch_turn`] chooses θ), which an affine combination of
//! the scene's points cannot express, since the planner turns the stick (issue 15's notes).

use world::features::{N_FEATURES, POINTS_TCP};

/// The lever ℓ (m) that weighs a touch's turn of the held stick against the hand's travel
/// (`touch_turn`): the turn minimises ‖p* − p₀‖² + (ℓθ)². Of 0, 0.1, 0.2, 0.3, 0.5 and 0.8 m,
/// 0.3 m matches the LGP solutions' turns best on the medium data (issue 15's notes).
pub const TOUCH_TURN_LEVER_M: f64 = 0.3;

/// A rigid motion of the table plane, w ↦ R(θ)·w + t, as (cos θ, sin θ, t_x, t_y).
pub type PlaneMotion = [f64; 4];

pub const IDENTITY: PlaneMotion = [1.0, 0.0, 0.0, 0.0];

/// The hand's x axis (along a held stick: the grasp aligns it, `lgp::terms::grasp`) from its
/// three points in φ (`hand`: TCP, the point back along the approach axis z, the point along
/// the finger axis y), x = y × z.
pub fn hand_x_axis(hand: &[f64]) -> [f64; 3] {
    let sub =
        |a: usize, b: usize| -> [f64; 3] { std::array::from_fn(|i| hand[a + i] - hand[b + i]) };
    let z = sub(0, 3).map(|v| v / -POINTS_TCP[1][2]);
    let y = sub(6, 0).map(|v| v / POINTS_TCP[2][1]);
    [
        y[1] * z[2] - y[2] * z[1],
        y[2] * z[0] - y[0] * z[2],
        y[0] * z[1] - y[1] * z[0],
    ]
}

/// The plane pose of hand `arm` (0 left, 1 right) in φ: its TCP's (x, y) and the yaw of its x
/// axis.
fn plane_pose(phi: &[f64], arm: usize) -> (f64, f64, f64) {
    let hand = &phi[9 * arm..9 * arm + 9];
    let x = hand_x_axis(hand);
    (hand[0], hand[1], x[1].atan2(x[0]))
}

/// `b` after `a`.
pub fn compose(b: &PlaneMotion, a: &PlaneMotion) -> PlaneMotion {
    let [cb, sb, bx, by] = *b;
    let [ca, sa, ax, ay] = *a;
    [
        cb * ca - sb * sa,
        sb * ca + cb * sa,
        cb * ax - sb * ay + bx,
        sb * ax + cb * ay + by,
    ]
}

pub fn apply(m: &PlaneMotion, w: [f64; 2]) -> [f64; 2] {
    [
        m[0] * w[0] - m[1] * w[1] + m[2],
        m[1] * w[0] + m[0] * w[1] + m[3],
    ]
}

/// The motion of a point fixed to hand `arm` from φ `from` to φ `to`, in the plane.
fn hand_motion(from: &[f64], to: &[f64], arm: usize) -> PlaneMotion {
    let (x0, y0, a0) = plane_pose(from, arm);
    let (x1, y1, a1) = plane_pose(to, arm);
    let (s, c) = (a1 - a0).sin_cos();
    [c, s, x1 - (c * x0 - s * y0), y1 - (s * x0 + c * y0)]
}

/// The hand holding the stick during phase `k` of `actions` (0 left, 1 right): the last
/// grasp's before phase k.
pub fn holder(actions: &[i64], k: usize) -> Option<usize> {
    use schemas::skeletons::ActionId;
    actions[..k]
        .iter()
        .rev()
        .find_map(|&a| match ActionId::from_id(a as u32) {
            Some(ActionId::GraspL) => Some(0),
            Some(ActionId::GraspR) => Some(1),
            _ => None,
        })
}

/// How the stick has moved from where Ω saw it by the switch into phase `k` of `actions`:
/// the holders' motions over phases 0..k composed, `switches[i]` being φ at the switch into
/// phase i (N_FEATURES each, at least k + 1 of them). A stick nobody has held yet stays.
pub fn carry(switches: &[f64], actions: &[i64], k: usize) -> PlaneMotion {
    let phi = |i: usize| &switches[i * N_FEATURES..(i + 1) * N_FEATURES];
    (0..k).fold(IDENTITY, |m, i| match holder(actions, i) {
        Some(arm) => compose(&hand_motion(phi(i), phi(i + 1), arm), &m),
        None => m,
    })
}

/// The turn θ (rad, in [−π, π]) of a touch with a held stick: with d the held end's offset
/// from the TCP and a the goal's (both in the plane), the TCP goes to p* = goal − R(θ)·d, and
/// θ minimises ‖p* − p₀‖² + (ℓθ)² = ‖a‖² + ‖d‖² − 2‖a‖‖d‖·cos(δ − θ) + (ℓθ)², δ the angle
/// from d to a. `lever` ℓ in m ([`TOUCH_TURN_LEVER_M`]). Solved on a 1° grid, then by
/// Newton's method from its best point.
pub fn touch_turn(d: [f64; 2], a: [f64; 2], lever: f64) -> f64 {
    use std::f64::consts::PI;
    let ad = (a[0].hypot(a[1])) * (d[0].hypot(d[1]));
    let delta = wrap(a[1].atan2(a[0]) - d[1].atan2(d[0]));
    let l2 = lever * lever;
    let cost = |t: f64| -2.0 * ad * (delta - t).cos() + l2 * t * t;
    let n = 360;
    let mut best = (f64::INFINITY, 0.0);
    for i in 0..=n {
        let t = -PI + 2.0 * PI * i as f64 / n as f64;
        let c = cost(t);
        if c < best.0 {
            best = (c, t);
        }
    }
    let mut t = best.1;
    for _ in 0..8 {
        let g = -2.0 * ad * (delta - t).sin() + 2.0 * l2 * t;
        let h = 2.0 * ad * (delta - t).cos() + 2.0 * l2;
        if h <= 0.0 {
            break;
        }
        let next = (t - g / h).clamp(-PI, PI);
        if cost(next) > cost(t) {
            break;
        }
        t = next;
    }
    t
}

fn wrap(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (a + PI).rem_euclid(TAU) - PI
}

/// The target of a touch with a held stick for the holding hand (9 values as in φ): `hand`
/// is its three points at the switch, `end` the stick's end to touch (x, y: Ω's, carried),
/// `goal` the goal's centre (3-D). The end in 3-D is the point of the hand's x axis over `end`
/// (the stick lies along it); the hand is turned about the vertical through its TCP by
/// [`touch_turn`]'s θ and moved so that the end is at the goal.
pub fn touch_target(hand: &[f64], end: [f64; 2], goal: [f64; 3], lever: f64) -> [f64; 9] {
    let x = hand_x_axis(hand);
    let p0 = [hand[0], hand[1], hand[2]];
    let flat = (x[0] * x[0] + x[1] * x[1]).max(1e-12);
    let lambda = ((end[0] - p0[0]) * x[0] + (end[1] - p0[1]) * x[1]) / flat;
    let d = [lambda * x[0], lambda * x[1], lambda * x[2]];
    let theta = touch_turn([d[0], d[1]], [goal[0] - p0[0], goal[1] - p0[1]], lever);
    let (s, c) = theta.sin_cos();
    let rot = |v: [f64; 3]| [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]];
    let rd = rot(d);
    let tcp = [goal[0] - rd[0], goal[1] - rd[1], goal[2] - rd[2]];
    let mut out = [0.0; 9];
    for k in 0..3 {
        let v = rot(std::array::from_fn(|i| hand[3 * k + i] - p0[i]));
        for i in 0..3 {
            out[3 * k + i] = tcp[i] + v[i];
        }
    }
    out
}

/// How far from the stick's end a handover's grasping hand takes it (m): the LGP solutions
/// grasp at their 3 cm margin from the end (`lgp::nlp` `grasp_margin_m`), 2 cm more here.
pub const HANDOVER_END_M: f64 = 0.05;

/// A hand's frame from its three points in φ: the TCP and the rotation [x y z], z from the
/// back point to the TCP, y towards the finger point orthogonalised against z, x = y × z.
pub fn frame(hand: &[f64]) -> ([f64; 3], [[f64; 3]; 3]) {
    let p = [hand[0], hand[1], hand[2]];
    let z = unit(std::array::from_fn(|i| hand[i] - hand[3 + i]));
    let yv: [f64; 3] = std::array::from_fn(|i| hand[6 + i] - hand[i]);
    let y = unit(std::array::from_fn(|i| yv[i] - dot(yv, z) * z[i]));
    (p, [cross(y, z), y, z])
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit(v: [f64; 3]) -> [f64; 3] {
    let n = dot(v, v).sqrt().max(1e-12);
    v.map(|x| x / n)
}

/// The target of a handover's grasping hand (9 values as in φ): on the stick where the
/// holder's target puts it, whatever the holder's target is. `holder_switch` is the holding
/// hand's three points at the switch (where it holds the stick that `ends`, Ω's end 1 and
/// end 2 in the plane, carried, show it holding), `holder_target` its target's. The ends are
/// fixed in the holder's frame (their heights on its x axis, along which the grasp laid the
/// stick) and moved with it to its target; the hand grasps [`HANDOVER_END_M`] from the end
/// on the far side of the stick's centre from the holder, its x axis along the stick towards
/// end 1 (as `lgp::terms::grasp` asks), its approach axis as near straight down as that
/// allows (both hands approach from above in the LGP solutions).
pub fn handover_target(
    holder_switch: &[f64],
    holder_target: &[f64],
    ends: [[f64; 2]; 2],
) -> [f64; 9] {
    let (p0, r0) = frame(holder_switch);
    let (p1, r1) = frame(holder_target);
    let x0 = r0[0];
    let flat = (x0[0] * x0[0] + x0[1] * x0[1]).max(1e-12);
    let moved = |e: [f64; 2]| -> [f64; 3] {
        let lambda = ((e[0] - p0[0]) * x0[0] + (e[1] - p0[1]) * x0[1]) / flat;
        let w = [e[0], e[1], p0[2] + lambda * x0[2]];
        let local: [f64; 3] =
            std::array::from_fn(|k| dot(r0[k], std::array::from_fn(|i| w[i] - p0[i])));
        std::array::from_fn(|i| p1[i] + (0..3).map(|k| r1[k][i] * local[k]).sum::<f64>())
    };
    let (e1, e2) = (moved(ends[0]), moved(ends[1]));
    let axis: [f64; 3] = std::array::from_fn(|i| e1[i] - e2[i]);
    let length = dot(axis, axis).sqrt();
    let x = unit(axis);
    // The holder's place along the stick at the switch, from the centre towards end 1.
    let centre = [
        0.5 * (ends[0][0] + ends[1][0]),
        0.5 * (ends[0][1] + ends[1][1]),
    ];
    let u = unit([ends[0][0] - ends[1][0], ends[0][1] - ends[1][1], 0.0]);
    let s1 = (p0[0] - centre[0]) * u[0] + (p0[1] - centre[1]) * u[1];
    let half = 0.5 * length;
    let s2 = -s1.signum() * (half - HANDOVER_END_M).max(0.0);
    let tcp: [f64; 3] = std::array::from_fn(|i| 0.5 * (e1[i] + e2[i]) + s2 * x[i]);
    let down = [0.0, 0.0, -1.0];
    let z = unit(std::array::from_fn(|i| down[i] - dot(down, x) * x[i]));
    let y = cross(z, x);
    let (back, side) = (-POINTS_TCP[1][2], POINTS_TCP[2][1]);
    let mut out = [0.0; 9];
    for i in 0..3 {
        out[i] = tcp[i];
        out[3 + i] = tcp[i] - back * z[i];
        out[6 + i] = tcp[i] + side * y[i];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use schemas::skeletons::ActionId;
    use std::f64::consts::PI;

    /// A hand's three points in φ for a TCP at `pos` pointing down, its x axis at `yaw`.
    fn hand(pos: [f64; 3], yaw: f64) -> [f64; 9] {
        let (s, c) = yaw.sin_cos();
        let (z, y) = ([0.0, 0.0, -1.0], [-s, c, 0.0]);
        let back = -POINTS_TCP[1][2];
        let side = POINTS_TCP[2][1];
        let mut h = [0.0; 9];
        for i in 0..3 {
            h[i] = pos[i];
            h[3 + i] = pos[i] - back * z[i];
            h[6 + i] = pos[i] + side * y[i];
        }
        h
    }

    fn phi(left: [f64; 9], right: [f64; 9]) -> Vec<f64> {
        left.iter().chain(&right).copied().collect()
    }

    /// Claimed: the stick is carried by the hand that holds it over each phase and by nothing
    /// else: over grasp(L), grasp(R), touchStick(end 1) a point fixed in the left hand's frame
    /// at its grasp is, by the switch into the touch, where that hand's motion over the
    /// handover put it (the right hand's motion meanwhile counts for nothing), and the stick
    /// has not moved by the switch into the handover.
    #[test]
    fn a_carried_point_follows_the_hand_that_holds_the_stick() {
        let actions = [
            ActionId::GraspL.id() as i64,
            ActionId::GraspR.id() as i64,
            ActionId::TouchStickEnd1.id() as i64,
        ];
        let (a, b) = (([-0.3, 0.5, 0.02], 0.4), ([0.05, 0.62, 0.25], 1.9));
        let switches: Vec<f64> = [
            phi(hand([-0.4, 0.2, 0.5], 0.0), hand([0.4, 0.2, 0.5], 0.0)),
            phi(hand(a.0, a.1), hand([0.3, 0.3, 0.4], -0.7)),
            phi(hand(b.0, b.1), hand([0.2, 0.6, 0.3], 2.5)),
        ]
        .concat();
        // A point 0.2 m along the left hand's x axis and 0.03 m across it, at the grasp.
        let fixed = |(p, yaw): ([f64; 3], f64)| {
            let (s, c) = f64::sin_cos(yaw);
            [p[0] + 0.2 * c - 0.03 * s, p[1] + 0.2 * s + 0.03 * c]
        };
        for k in 0..2 {
            let m = carry(&switches, &actions, k);
            for (got, want) in m.iter().zip(IDENTITY) {
                assert!((got - want).abs() < 1e-12, "phase {k}: {m:?}");
            }
        }
        let got = apply(&carry(&switches, &actions, 2), fixed(a));
        let want = fixed(b);
        let err = (got[0] - want[0]).hypot(got[1] - want[1]);
        assert!(
            err < 1e-12,
            "carried to {got:?}, the hand put it at {want:?}"
        );
    }

    /// The cost touch_turn minimises, ‖p* − p₀‖² + (ℓθ)².
    fn travel(d: [f64; 2], a: [f64; 2], lever: f64, t: f64) -> f64 {
        let (s, c) = t.sin_cos();
        let p = [a[0] - (c * d[0] - s * d[1]), a[1] - (s * d[0] + c * d[1])];
        p[0] * p[0] + p[1] * p[1] + (lever * t).powi(2)
    }

    /// Claimed: the touch target is the switch pose turned about the vertical and moved so that
    /// the held end (on the hand's x axis, 0.25 m out, at the stick's height) is at the goal;
    /// its turn minimises travel plus (ℓθ)², below every angle of a 0.01° scan; with ℓ = 0 the
    /// TCP lands on the circle about the goal where it is nearest its start.
    #[test]
    fn a_touch_target_puts_the_held_end_on_the_goal_by_a_turn_about_the_vertical() {
        let tilt = 0.2f64;
        // A hand whose x axis rises by `tilt`: TCP, back point, finger point.
        let (p0, yaw) = ([0.1, 0.45, 0.02], 0.7f64);
        let x = [yaw.cos() * tilt.cos(), yaw.sin() * tilt.cos(), tilt.sin()];
        let y = [-yaw.sin(), yaw.cos(), 0.0];
        let z = [
            x[1] * y[2] - x[2] * y[1],
            x[2] * y[0] - x[0] * y[2],
            x[0] * y[1] - x[1] * y[0],
        ];
        let mut h = [0.0; 9];
        for i in 0..3 {
            h[i] = p0[i];
            h[3 + i] = p0[i] + POINTS_TCP[1][2] * z[i];
            h[6 + i] = p0[i] + POINTS_TCP[2][1] * y[i];
        }
        let ax = hand_x_axis(&h);
        assert!((0..3).all(|i| (ax[i] - x[i]).abs() < 1e-12), "{ax:?}");
        let reach = 0.25;
        let end = [p0[0] + reach * x[0], p0[1] + reach * x[1]];
        let goal = [-0.2, 0.7, world::scene::GOAL_HEIGHT_M];
        for lever in [0.0, TOUCH_TURN_LEVER_M, 2.0] {
            let t = touch_target(&h, end, goal, lever);
            let tx = hand_x_axis(&t);
            let end_at: [f64; 3] = std::array::from_fn(|i| t[i] + reach * tx[i]);
            for i in 0..3 {
                let e = end_at[i] - goal[i];
                assert!(
                    e.abs() < 1e-12,
                    "lever {lever}: the end is off the goal by {e} in {i}"
                );
            }
            // A turn about the vertical: heights and the points' distances kept.
            for k in 1..3 {
                let rise = |v: &[f64]| v[3 * k + 2] - v[2];
                assert!((rise(&t) - rise(&h)).abs() < 1e-12);
                let dist = |v: &[f64]| {
                    (0..3)
                        .map(|i| (v[3 * k + i] - v[i]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                };
                assert!((dist(&t) - dist(&h)).abs() < 1e-12);
            }
            let turn = (tx[1].atan2(tx[0]) - x[1].atan2(x[0]) + PI).rem_euclid(2.0 * PI) - PI;
            let d = [reach * x[0], reach * x[1]];
            let a = [goal[0] - p0[0], goal[1] - p0[1]];
            let best = (0..=36_000)
                .map(|i| travel(d, a, lever, -PI + 2.0 * PI * i as f64 / 36_000.0))
                .fold(f64::INFINITY, f64::min);
            let got = travel(d, a, lever, turn);
            assert!(
                got <= best + 1e-9,
                "lever {lever}: {got} above the scan's {best}"
            );
            if lever == 0.0 {
                let r = d[0].hypot(d[1]);
                let away = [p0[0] - goal[0], p0[1] - goal[1]];
                let n = away[0].hypot(away[1]);
                for i in 0..2 {
                    let want = goal[i] + r * away[i] / n;
                    assert!((t[i] - want).abs() < 1e-6, "{i}: {} against {want}", t[i]);
                }
            }
        }
    }

    /// Claimed: a handover's grasping hand goes onto the stick where the holder's target puts
    /// it: with the holder at its grasp 0.1 m from the centre towards end 1 and its target the
    /// switch pose rotated (about a tilted axis) and moved, the target TCP is on the moved
    /// stick HANDOVER_END_M from end 2 (the far side), its x axis along the moved stick
    /// towards end 1, its approach axis perpendicular to it and pointing down.
    #[test]
    fn a_handovers_target_is_on_the_stick_where_the_holders_target_puts_it() {
        let (yaw, length) = (0.6f64, 0.46);
        let u = [yaw.cos(), yaw.sin(), 0.0];
        let centre = [0.1, 0.5, world::scene::STICK_RADIUS_M];
        let at = |s: f64| -> [f64; 3] { std::array::from_fn(|i| centre[i] + s * u[i]) };
        let (e1, e2) = (at(0.5 * length), at(-0.5 * length));
        let switch = hand(at(0.1), yaw);
        // A rotation by 0.8 rad about the unit axis n (Rodrigues), then a move by t.
        let n = unit([0.3, -0.2, 1.0]);
        let (sa, ca) = 0.8f64.sin_cos();
        let rot = |v: [f64; 3]| -> [f64; 3] {
            let c = cross(n, v);
            let d = dot(n, v);
            std::array::from_fn(|i| v[i] * ca + c[i] * sa + n[i] * d * (1.0 - ca))
        };
        let t = [-0.05, 0.1, 0.2];
        let pivot = [switch[0], switch[1], switch[2]];
        let motion = |w: [f64; 3]| -> [f64; 3] {
            let r = rot(std::array::from_fn(|i| w[i] - pivot[i]));
            std::array::from_fn(|i| pivot[i] + r[i] + t[i])
        };
        let target: Vec<f64> = (0..3)
            .flat_map(|k| motion([switch[3 * k], switch[3 * k + 1], switch[3 * k + 2]]))
            .collect();
        let got = handover_target(&switch, &target, [[e1[0], e1[1]], [e2[0], e2[1]]]);
        let (m1, m2) = (motion(e1), motion(e2));
        let x = unit(std::array::from_fn(|i| m1[i] - m2[i]));
        let want: [f64; 3] = std::array::from_fn(|i| m2[i] + HANDOVER_END_M * x[i]);
        for i in 0..3 {
            assert!(
                (got[i] - want[i]).abs() < 1e-9,
                "TCP {i}: {} against {}",
                got[i],
                want[i]
            );
        }
        let (_, r) = frame(&got);
        assert!(
            (dot(r[0], x) - 1.0).abs() < 1e-9,
            "x axis {:?} against the stick's {x:?}",
            r[0]
        );
        assert!(
            dot(r[2], x).abs() < 1e-9 && r[2][2] < -0.5,
            "approach axis {:?}",
            r[2]
        );
        // With the holder on end 2's side instead, the hand takes end 1's.
        let other = handover_target(
            &hand(at(-0.1), yaw),
            &hand(at(-0.1), yaw),
            [[e1[0], e1[1]], [e2[0], e2[1]]],
        );
        let want = at(0.5 * length - HANDOVER_END_M);
        for i in 0..3 {
            assert!(
                (other[i] - want[i]).abs() < 1e-9,
                "TCP {i}: {} against {}",
                other[i],
                want[i]
            );
        }
    }
}
