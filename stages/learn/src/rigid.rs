//! A held stick as a rigid body (`train.target_rigid`): where the hands have carried it by the
//! switch into a phase, and where a touch or a handover with it must put a hand.
//!
//! Ω reads the stick where it lies in the initial image. Once a hand holds it, the stick moves
//! with that hand, so its ends at the switch into phase k are Ω's (on the table, at the stick's
//! radius) moved by the holders' motions over the phases before, and turned by each grasp's
//! closing jaws into the pads' plane ([`carried_stick`]). A touch with the held stick then has a
//! target with no free parameters: the holding hand's pose at the switch turned about the
//! vertical by θ and moved so that the stick's end lands on the goal ([`touch_target`];
//! [`touch_turn`] chooses θ), which an affine combination of the scene's points cannot
//! express, since the planner turns the stick (issue 15's notes). A handover's grasping hand
//! goes onto the stick where the holder's target carries it ([`handover_target`]).

use world::features::{N_FEATURES, POINTS_TCP};

/// The lever ℓ (m) that weighs a touch's turn of the held stick against the hand's travel
/// (`touch_turn`): the turn minimises ‖p* − p₀‖² + (ℓθ)². Of 0, 0.1, 0.2, 0.3, 0.5 and 0.8 m,
/// 0.3 m matches the LGP solutions' turns best on the medium data (issue 15's notes).
pub const TOUCH_TURN_LEVER_M: f64 = 0.3;

/// How far from the stick's end a handover's grasping hand takes it (m): the LGP solutions
/// grasp at their 3 cm margin from the end (`lgp::nlp` `grasp_margin_m`), 2 cm more here.
pub const HANDOVER_END_M: f64 = 0.05;

/// The stick's two ends in 3-D (end 1, end 2).
pub type StickEnds = [[f64; 3]; 2];

type Frame = ([f64; 3], [[f64; 3]; 3]);

/// A hand's frame from its three points in φ: the TCP and the axes [x, y, z], z from the
/// back point to the TCP, y towards the finger point orthogonalised against z, x = y × z.
pub fn frame(hand: &[f64]) -> Frame {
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

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| a[i] - b[i])
}

/// `w` in `from`'s frame, put in `to`'s: the motion of a point fixed to a hand.
fn moved(from: &Frame, to: &Frame, w: [f64; 3]) -> [f64; 3] {
    let local: [f64; 3] = std::array::from_fn(|k| dot(from.1[k], sub(w, from.0)));
    std::array::from_fn(|i| to.0[i] + (0..3).map(|k| to.1[k][i] * local[k]).sum::<f64>())
}

/// The hand holding the stick during phase `k` of `actions` (0 left, 1 right): the last
/// grasp's before phase k.
pub fn holder(actions: &[i64], k: usize) -> Option<usize> {
    actions[..k].iter().rev().find_map(|&a| grasping_hand(a))
}

fn grasping_hand(action: i64) -> Option<usize> {
    use schemas::skeletons::ActionId;
    match ActionId::from_id(action as u32) {
        Some(ActionId::GraspL) => Some(0),
        Some(ActionId::GraspR) => Some(1),
        _ => None,
    }
}

/// The stick's ends as a parallel-jaw grasp by a hand of frame `hand` leaves them: turned
/// about the point of the axis nearest the TCP until the axis lies in the pads' plane (across
/// the closing axis y), about the vertical for a stick that lay on the table (`on_table`),
/// by the least angle otherwise, end 1 staying on its side; unchanged where the plane leaves no
/// such direction.
fn closed_on(ends: StickEnds, hand: &Frame, on_table: bool) -> StickEnds {
    let (tcp, [_, y, _]) = *hand;
    let u = unit(sub(ends[0], ends[1]));
    let v = if on_table {
        cross(y, [0.0, 0.0, 1.0])
    } else {
        std::array::from_fn(|i| u[i] - y[i] * dot(y, u))
    };
    if dot(v, v).sqrt() < 0.3 {
        return ends;
    }
    let mut u2 = unit(v);
    if dot(u2, u) < 0.0 {
        u2 = u2.map(|x| -x);
    }
    let s = dot(sub(tcp, ends[1]), u);
    let pivot: [f64; 3] = std::array::from_fn(|i| ends[1][i] + s * u[i]);
    let reach = |e: [f64; 3]| dot(sub(e, pivot), u);
    let at = |d: f64| std::array::from_fn(|i| pivot[i] + d * u2[i]);
    [at(reach(ends[0])), at(reach(ends[1]))]
}

/// Where the stick's ends are at the switch into phase `k` of `actions`: Ω's ends (`ends`,
/// x and y) on the table at the stick's radius, then over each phase i < k moved with the hand
/// holding it (from its pose at the switch into phase i to the one at the switch into
/// i + 1), and at the end of a grasp closed on by the grasping hand ([`closed_on`]).
/// `switches[i]` is φ at the switch into phase i (N_FEATURES each, at least k + 1).
pub fn carried_stick(
    ends: [[f64; 2]; 2],
    switches: &[f64],
    actions: &[i64],
    k: usize,
) -> StickEnds {
    let r = world::scene::STICK_RADIUS_M;
    let hand = |i: usize, arm: usize| frame(&switches[i * N_FEATURES + 9 * arm..][..9]);
    let mut at = ends.map(|e| [e[0], e[1], r]);
    for i in 0..k {
        let held = holder(actions, i);
        if let Some(h) = held {
            let (from, to) = (hand(i, h), hand(i + 1, h));
            at = at.map(|e| moved(&from, &to, e));
        }
        if let Some(g) = grasping_hand(actions[i]) {
            at = closed_on(at, &hand(i + 1, g), held.is_none());
        }
    }
    at
}

/// How far from its shoulder (the second joint's axis) a hand's target is kept without cost
/// (m): the LGP solutions' first grasps and touches lie p90 0.88 m from it, and a stretched
/// Panda, whose TCP reaches about 1 m, loses a direction of motion before it gets there.
pub const REACH_M: f64 = 0.85;

/// The weight of a touch target's excess beyond [`REACH_M`] against its travel (1/1, m²).
pub const REACH_WEIGHT: f64 = 100.0;

/// The shoulder of `arm` (0 left, 1 right): its base raised by the first link.
pub fn shoulder(arm: usize) -> [f64; 3] {
    let a = if arm == 0 {
        world::Arm::Left
    } else {
        world::Arm::Right
    };
    let base = world::kinematics::base_pose(a);
    let d1 = world::kinematics::DH_D_M[0];
    std::array::from_fn(|i| base.pos[i] + base.rot[(i, 2)] * d1)
}

/// The turn θ (rad, in [−π, π]) of a touch with a held stick by the hand whose TCP is at `p0`
/// holding the end at offset `d` from it (3-D): the TCP goes to p*(θ) = goal − R(θ)·d, and θ
/// minimises ‖p* − p₀‖² (in the plane) + (ℓθ)² + w·max(0, ‖p* − shoulder‖ − REACH_M)²,
/// `lever` ℓ in m ([`TOUCH_TURN_LEVER_M`]), w = [`REACH_WEIGHT`]: the least travel and turn
/// that keeps the hand within reach. Solved on a 0.5° grid, then by golden-section search
/// within a grid step of its best point.
pub fn touch_turn(
    p0: [f64; 3],
    d: [f64; 3],
    goal: [f64; 3],
    shoulder: [f64; 3],
    lever: f64,
) -> f64 {
    use std::f64::consts::PI;
    let cost = |t: f64| {
        let (s, c) = t.sin_cos();
        let p = [
            goal[0] - (c * d[0] - s * d[1]),
            goal[1] - (s * d[0] + c * d[1]),
            goal[2] - d[2],
        ];
        let travel = (p[0] - p0[0]).powi(2) + (p[1] - p0[1]).powi(2);
        let out = (dot(sub(p, shoulder), sub(p, shoulder)).sqrt() - REACH_M).max(0.0);
        travel + (lever * t).powi(2) + REACH_WEIGHT * out * out
    };
    let n = 720;
    let step = 2.0 * PI / n as f64;
    let best = (0..=n)
        .map(|i| -PI + step * i as f64)
        .fold((f64::INFINITY, 0.0), |b, t| {
            let c = cost(t);
            if c < b.0 { (c, t) } else { b }
        })
        .1;
    let (mut lo, mut hi) = ((best - step).max(-PI), (best + step).min(PI));
    let g = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..40 {
        let (a, b) = (hi - g * (hi - lo), lo + g * (hi - lo));
        if cost(a) < cost(b) {
            hi = b;
        } else {
            lo = a;
        }
    }
    0.5 * (lo + hi)
}

/// The target of a touch with a held stick for hand `arm` (9 values as in φ): `hand` is its
/// three points at the switch, `end` the stick's end to touch there (3-D, carried), `goal` the
/// goal's centre. The hand is turned about the vertical through its TCP by [`touch_turn`]'s θ
/// and moved so that the end is at the goal.
pub fn touch_target(
    hand: &[f64],
    arm: usize,
    end: [f64; 3],
    goal: [f64; 3],
    lever: f64,
) -> [f64; 9] {
    let p0 = [hand[0], hand[1], hand[2]];
    let d = sub(end, p0);
    let theta = touch_turn(p0, d, goal, shoulder(arm), lever);
    let (s, c) = theta.sin_cos();
    let rot = |v: [f64; 3]| [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]];
    let tcp = sub(goal, rot(d));
    let mut out = [0.0; 9];
    for k in 0..3 {
        let v = rot(std::array::from_fn(|i| hand[3 * k + i] - p0[i]));
        for i in 0..3 {
            out[3 * k + i] = tcp[i] + v[i];
        }
    }
    out
}

/// The target of a first grasp (9 values as in φ): the heads' hand (`heads`: its heights and
/// its turn) moved in the plane so that its TCP is over the point of the stick's axis nearest
/// the hand's TCP at the switch (`switch_tcp`), kept [`HANDOVER_END_M`] from the ends. The LGP
/// solutions grasp p50 4 cm from that point; a constant weight per symbol cannot follow where
/// along the stick the planner grasped, and may put the target beyond the arm's reach.
pub fn first_grasp_target(heads: &[f64], switch_tcp: [f64; 3], ends: StickEnds) -> [f64; 9] {
    let centre: [f64; 3] = std::array::from_fn(|i| 0.5 * (ends[0][i] + ends[1][i]));
    let axis = sub(ends[0], ends[1]);
    let half = 0.5 * (axis[0].hypot(axis[1]));
    let u = unit([axis[0], axis[1], 0.0]);
    let lim = (half - HANDOVER_END_M).max(0.0);
    let s =
        ((switch_tcp[0] - centre[0]) * u[0] + (switch_tcp[1] - centre[1]) * u[1]).clamp(-lim, lim);
    let shift = [
        centre[0] + s * u[0] - heads[0],
        centre[1] + s * u[1] - heads[1],
    ];
    std::array::from_fn(|i| heads[i] + if i % 3 < 2 { shift[i % 3] } else { 0.0 })
}

/// A first grasp's target `hand` (9 values as in φ) for arm `arm` (0 left, 1 right) kept
/// within reach of the arm's [`shoulder`]: a TCP farther than [`REACH_M`] from it slides in the
/// plane along the stick's axis (`ends`), its heights and turn kept, to the nearest place
/// within [`REACH_M`], no nearer an end than [`HANDOVER_END_M`]; where no such place is within
/// reach, to the one nearest the shoulder. A target within reach is returned as it is. The
/// heads place a first grasp by fixed weights on the stick's points, which may leave it
/// beyond what the arm can reach on a long stick; the planner grasps within reach (issue 15's
/// notes).
pub fn within_reach(hand: &[f64], arm: usize, ends: StickEnds) -> [f64; 9] {
    let mut out: [f64; 9] = std::array::from_fn(|i| hand[i]);
    let w = sub([hand[0], hand[1], hand[2]], shoulder(arm));
    let (ww, r2) = (dot(w, w), REACH_M * REACH_M);
    if ww <= r2 {
        return out;
    }
    let axis = sub(ends[0], ends[1]);
    let u = unit([axis[0], axis[1], 0.0]);
    let centre: [f64; 3] = std::array::from_fn(|i| 0.5 * (ends[0][i] + ends[1][i]));
    let lim = (0.5 * axis[0].hypot(axis[1]) - HANDOVER_END_M).max(0.0);
    let s0 = (hand[0] - centre[0]) * u[0] + (hand[1] - centre[1]) * u[1];
    let t = least_slide(dot(w, u), ww, REACH_M);
    let slide = (s0 + t).clamp(-lim, lim) - s0;
    for k in 0..3 {
        out[3 * k] += slide * u[0];
        out[3 * k + 1] += slide * u[1];
    }
    out
}

/// The least slide t along a unit direction u that brings a point at w from the shoulder
/// (‖w‖ > R = `reach`, `b` = w·u, `ww` = ‖w‖²) within R, or the one nearest the
/// shoulder where no slide does. ‖w + t·u‖² = ‖w‖² + 2tb + t² ≤ R²: the roots' product
/// ‖w‖² − R² is positive, so both lie on one side of t = 0 and the nearer one is the least.
fn least_slide(b: f64, ww: f64, reach: f64) -> f64 {
    let disc = b * b - ww + reach * reach;
    if disc < 0.0 {
        -b
    } else {
        let root = disc.sqrt();
        if b > 0.0 { -b + root } else { -b - root }
    }
}

/// How near a handover's grasping hand may slide to the holder's TCP along the stick
/// ([`handover_within_reach`]), m: the two hands' fingers and palms side by side.
pub const HANDOVER_GAP_M: f64 = 0.1;

/// A handover holder's target `hand` (9 values as in φ) for arm `arm` kept within reach: a
/// TCP farther than [`REACH_M`] from the shoulder moves in the plane straight towards it
/// (heights and turn kept) until it is [`REACH_M`] away, or over it where its height alone
/// is more. The stick, fixed in the hand, moves with it.
pub fn hold_within_reach(hand: &[f64], arm: usize) -> [f64; 9] {
    let mut out: [f64; 9] = std::array::from_fn(|i| hand[i]);
    let sh = shoulder(arm);
    let w = sub([hand[0], hand[1], hand[2]], sh);
    if dot(w, w) <= REACH_M * REACH_M {
        return out;
    }
    let rho = w[0].hypot(w[1]);
    let keep = (REACH_M * REACH_M - w[2] * w[2]).max(0.0).sqrt() / rho.max(1e-12);
    for k in 0..3 {
        out[3 * k] -= (1.0 - keep) * w[0];
        out[3 * k + 1] -= (1.0 - keep) * w[1];
    }
    out
}

/// A handover holder's target `hand` with the turn of the holder's hand at the switch
/// (`switch`, 9 values as in φ): the switch's points moved so that its TCP is `hand`'s. The
/// hand, and the stick fixed in it, only translate.
pub fn hold_turn(hand: &[f64], switch: &[f64]) -> [f64; 9] {
    std::array::from_fn(|i| switch[i] - switch[i % 3] + hand[i % 3])
}

/// A parallel-jaw grasp's target `target` (9 values as in φ), or the same grasp half a turn
/// about its approach axis, whichever has its x axis nearer the grasping hand's at the switch
/// (`now`, 9 values as in φ): the finger point mirrored through the TCP, the TCP and the back
/// point kept. The jaws close the same either way; the LGP's grasp term turns the hand's x
/// axis towards end 1 ([`handover_target`] too), which can leave the wrist more than a
/// quarter turn to go and take it to its limit.
pub fn nearer_half_turn(target: [f64; 9], now: &[f64]) -> [f64; 9] {
    if dot(frame(&target).1[0], frame(now).1[0]) >= 0.0 {
        return target;
    }
    let mut out = target;
    for i in 0..3 {
        out[6 + i] = 2.0 * target[i] - target[6 + i];
    }
    out
}

/// [`handover_target`] kept within reach of the grasping arm `arm`: a grasp farther than
/// `reach` (m; [`REACH_M`] by default, `EnergyConfig::handover_reach_m`) from that arm's
/// shoulder slides along the stick (where the holder's target
/// carries it) towards the holder, by the least slide that brings it within reach, stopping
/// [`HANDOVER_GAP_M`] short of the holder's TCP. The far end the planner hands over at may
/// lie beyond the other arm's reach where the holder's target is a mean over scenes.
pub fn handover_within_reach(
    holder_switch: &[f64],
    holder_target: &[f64],
    ends: StickEnds,
    arm: usize,
    reach: f64,
) -> [f64; 9] {
    let mut out = handover_target(holder_switch, holder_target, ends);
    let w = sub([out[0], out[1], out[2]], shoulder(arm));
    let ww = dot(w, w);
    if ww <= reach * reach {
        return out;
    }
    let (from, to) = (frame(holder_switch), frame(holder_target));
    let x = unit(sub(moved(&from, &to, ends[0]), moved(&from, &to, ends[1])));
    // From the grasp to the holder along the stick, less the gap; no slide past it.
    let along = dot(sub(to.0, [out[0], out[1], out[2]]), x);
    let room = along - along.signum() * HANDOVER_GAP_M;
    let room = if room * along > 0.0 { room } else { 0.0 };
    let t = least_slide(dot(w, x), ww, reach).clamp(room.min(0.0), room.max(0.0));
    for k in 0..3 {
        for i in 0..3 {
            out[3 * k + i] += t * x[i];
        }
    }
    out
}

/// The lever a touch with the held stick leaves beyond the least one (m,
/// [`least_lever`]): at the least lever the touch's TCP is [`REACH_M`] from the shoulder,
/// the arm stretched; 5 cm more leaves the turn room.
pub const LEVER_MARGIN_M: f64 = 0.05;

/// The least lever (m, from the grasp to the touched end along the stick) with which arm
/// `arm` can hold the stick's end on `goal` within [`REACH_M`] of its shoulder, and
/// [`LEVER_MARGIN_M`] more. Turned about the goal, the TCP sweeps a circle of the lever's
/// radius in the plane, whose point nearest the shoulder is D − ℓ from it (D the goal's
/// distance from the shoulder in the plane), at the goal's height (the hand holds the stick
/// on its axis): within reach where D − ℓ ≤ √(REACH_M² − dz²).
pub fn least_lever(arm: usize, goal: [f64; 3]) -> f64 {
    let w = sub(goal, shoulder(arm));
    let rho = (REACH_M * REACH_M - w[2] * w[2]).max(0.0).sqrt();
    w[0].hypot(w[1]) - rho + LEVER_MARGIN_M
}

/// The slide t along a line p₀ + t·x (x unit) for a grasp at p₀ by arm `arm` that leaves
/// the lever to a touched end at `end` (its coordinate along x from p₀) at least `lever`:
/// none (0) where it does already; else the least slide within `range` (the stick's margins
/// and the holder's gap) and within `reach` of the shoulder that does, or where none does
/// the place within both nearest to one that does; 0 where no place on the line is within
/// both. `w` is p₀ from the shoulder, so that the reach's slides solve ‖w + t·x‖ ≤ `reach`.
fn lever_slide(
    w: [f64; 3],
    x: [f64; 3],
    range: (f64, f64),
    end: f64,
    lever: f64,
    reach: f64,
) -> f64 {
    // The lever's bound: the grasp stays `lever` short of the end, on its side.
    let (lo, hi) = if end > 0.0 {
        (f64::NEG_INFINITY, end - lever)
    } else {
        (end + lever, f64::INFINITY)
    };
    if (lo..=hi).contains(&0.0) {
        return 0.0;
    }
    let b = dot(w, x);
    let disc = b * b - dot(w, w) + reach * reach;
    if disc < 0.0 {
        return 0.0;
    }
    let (r_lo, r_hi) = (
        (-b - disc.sqrt()).max(range.0),
        (-b + disc.sqrt()).min(range.1),
    );
    if r_lo > r_hi {
        return 0.0;
    }
    let (a, z) = (r_lo.max(lo), r_hi.min(hi));
    if a <= z {
        0f64.clamp(a, z)
    } else if end > 0.0 {
        r_lo
    } else {
        r_hi
    }
}

/// A first grasp's target `hand` (9 values as in φ, after [`within_reach`]) for arm `arm`
/// when the next phase touches `goal` with end `end` (0: end 1, 1: end 2) of the stick
/// (`ends`): where the grasp leaves a lever along the stick to that end shorter than
/// [`least_lever`], the target slides in the plane along the stick (heights and turn kept)
/// by the least slide that leaves it, no nearer an end than [`HANDOVER_END_M`] and within
/// [`REACH_M`] of the shoulder; where no place does both, to the place within reach nearest
/// one that does. The planner chooses where along the stick to grasp together with the touch
/// that follows; a grasp too near the touched end leaves no turn of the stick that brings
/// the hand within reach (issue 15's notes).
pub fn first_grasp_with_lever(
    hand: &[f64],
    arm: usize,
    ends: StickEnds,
    end: usize,
    goal: [f64; 3],
) -> [f64; 9] {
    slide_to_lever(hand, arm, ends, end, least_lever(arm, goal), false)
}

/// A first grasp's target `hand` (9 values as in φ, after [`within_reach`]) for arm `arm`
/// when the next phase hands the stick to the other arm and the one after that touches
/// `goal` with end `end` (0: end 1, 1: end 2). The other hand takes the stick on the far side
/// of the centre from this one ([`handover_target`]) and slides towards it no nearer than
/// [`HANDOVER_GAP_M`] ([`handover_with_lever`]), so where this grasp is on the far side of the
/// centre from the touched end, the other hand grasps between it and that end, and its lever
/// is at most this grasp's distance from the end less the gap: this grasp then slides along
/// the stick, as [`first_grasp_with_lever`] does, until that distance is the other arm's
/// [`least_lever`] and the gap. A grasp on the touched end's side leaves the other hand the
/// far end, and the whole stick as its lever, and is returned as it is.
pub fn first_grasp_before_handover(
    hand: &[f64],
    arm: usize,
    ends: StickEnds,
    end: usize,
    goal: [f64; 3],
) -> [f64; 9] {
    let lever = least_lever(1 - arm, goal) + HANDOVER_GAP_M;
    slide_to_lever(hand, arm, ends, end, lever, true)
}

/// `hand` slid in the plane along the stick by [`lever_slide`] until its distance from end
/// `end` along it is `lever`, within reach of arm `arm` and the ends' margins; with
/// `far_side_only`, only a hand on the far side of the stick's centre from that end moves.
fn slide_to_lever(
    hand: &[f64],
    arm: usize,
    ends: StickEnds,
    end: usize,
    lever: f64,
    far_side_only: bool,
) -> [f64; 9] {
    let mut out: [f64; 9] = std::array::from_fn(|i| hand[i]);
    let axis = sub(ends[0], ends[1]);
    let u = unit([axis[0], axis[1], 0.0]);
    let centre: [f64; 3] = std::array::from_fn(|i| 0.5 * (ends[0][i] + ends[1][i]));
    let half = 0.5 * axis[0].hypot(axis[1]);
    let lim = (half - HANDOVER_END_M).max(0.0);
    let s0 = (hand[0] - centre[0]) * u[0] + (hand[1] - centre[1]) * u[1];
    let w = sub([hand[0], hand[1], hand[2]], shoulder(arm));
    let to_end = if end == 0 { half - s0 } else { -half - s0 };
    // On the end's side of the centre, the hand is nearer the end than half the stick.
    if far_side_only && to_end.abs() < half {
        return out;
    }
    let t = lever_slide(w, u, (-lim - s0, lim - s0), to_end, lever, REACH_M);
    for k in 0..3 {
        out[3 * k] += t * u[0];
        out[3 * k + 1] += t * u[1];
    }
    out
}

/// [`handover_within_reach`] when the next phase touches `goal` with end `end` (0: end 1,
/// 1: end 2) held by the grasping arm `arm`: where the grasp leaves a lever along the stick
/// (where the holder's target carries it) to that end shorter than [`least_lever`], it
/// slides along the stick by the least slide that leaves it, stopping [`HANDOVER_GAP_M`]
/// short of the holder, [`HANDOVER_END_M`] from the ends and within `reach` of its own
/// shoulder; where no place does all, to the place nearest one that does.
pub fn handover_with_lever(
    holder_switch: &[f64],
    holder_target: &[f64],
    ends: StickEnds,
    arm: usize,
    end: usize,
    goal: [f64; 3],
    reach: f64,
) -> [f64; 9] {
    let mut out = handover_within_reach(holder_switch, holder_target, ends, arm, reach);
    let (from, to) = (frame(holder_switch), frame(holder_target));
    let carried = ends.map(|e| moved(&from, &to, e));
    let x = unit(sub(carried[0], carried[1]));
    let p0 = [out[0], out[1], out[2]];
    let along = |p: [f64; 3]| dot(sub(p, p0), x);
    let (c1, c2, h) = (along(carried[0]), along(carried[1]), along(to.0));
    let (mut lo, mut hi) = (c2 + HANDOVER_END_M, c1 - HANDOVER_END_M);
    if h > 0.0 {
        hi = hi.min(h - HANDOVER_GAP_M);
    } else {
        lo = lo.max(h + HANDOVER_GAP_M);
    }
    let t = lever_slide(
        sub(p0, shoulder(arm)),
        x,
        (lo, hi),
        [c1, c2][end],
        least_lever(arm, goal),
        reach,
    );
    for k in 0..3 {
        for i in 0..3 {
            out[3 * k + i] += t * x[i];
        }
    }
    out
}

/// The target of a handover's grasping hand (9 values as in φ): on the stick where the
/// holder's target puts it, whatever the holder's target is. `holder_switch` is the holding
/// hand's three points at the switch, `holder_target` its target's, `ends` the stick's ends
/// at the switch (carried). The ends are fixed in the holder's frame and moved with it to its
/// target; the hand grasps [`HANDOVER_END_M`] from the end on the far side of the stick's
/// centre from the holder, its x axis along the stick towards end 1 (as `lgp::terms::grasp`
/// asks), its approach axis as near straight down as that allows (both hands approach from
/// above in the LGP solutions).
pub fn handover_target(holder_switch: &[f64], holder_target: &[f64], ends: StickEnds) -> [f64; 9] {
    let (from, to) = (frame(holder_switch), frame(holder_target));
    let (e1, e2) = (moved(&from, &to, ends[0]), moved(&from, &to, ends[1]));
    let axis = sub(e1, e2);
    let half = 0.5 * dot(axis, axis).sqrt();
    let x = unit(axis);
    // The holder's place along the stick, from the centre towards end 1.
    let centre: [f64; 3] = std::array::from_fn(|i| 0.5 * (ends[0][i] + ends[1][i]));
    let s1 = dot(sub(from.0, centre), unit(sub(ends[0], ends[1])));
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

    /// Claimed: the train stage's default handover reach, which it declares without linking
    /// this crate, is this crate's reach.
    #[test]
    fn the_train_stage_declares_the_reach_as_the_handovers_default() {
        assert_eq!(train_stage::TrainConfig::RIGID_REACH_M, REACH_M);
    }
    use schemas::skeletons::ActionId;
    use std::f64::consts::PI;

    /// A hand's three points in φ for a TCP at `pos` pointing down, its x axis at `yaw`.
    fn hand(pos: [f64; 3], yaw: f64) -> [f64; 9] {
        let (s, c) = yaw.sin_cos();
        let (z, y) = ([0.0, 0.0, -1.0], [-s, c, 0.0]);
        let mut h = [0.0; 9];
        for i in 0..3 {
            h[i] = pos[i];
            h[3 + i] = pos[i] + POINTS_TCP[1][2] * z[i];
            h[6 + i] = pos[i] + POINTS_TCP[2][1] * y[i];
        }
        h
    }

    /// A stick lying on the table centred at `centre` (x, y) along `yaw`, `length` long: the
    /// point of its axis `s` from the centre towards end 1, and its ends.
    fn lying(centre: [f64; 2], yaw: f64, length: f64) -> (impl Fn(f64) -> [f64; 3], StickEnds) {
        let c = [centre[0], centre[1], world::scene::STICK_RADIUS_M];
        let u = [yaw.cos(), yaw.sin(), 0.0];
        let at = move |s: f64| -> [f64; 3] { std::array::from_fn(|i| c[i] + s * u[i]) };
        let ends = [at(0.5 * length), at(-0.5 * length)];
        (at, ends)
    }

    fn phi(left: [f64; 9], right: [f64; 9]) -> Vec<f64> {
        left.iter().chain(&right).copied().collect()
    }

    /// A rotation by `angle` about the unit axis `n` (Rodrigues) about `pivot`, then a move by
    /// `t`.
    fn motion(
        n: [f64; 3],
        angle: f64,
        pivot: [f64; 3],
        t: [f64; 3],
    ) -> impl Fn([f64; 3]) -> [f64; 3] {
        let n = unit(n);
        let (sa, ca) = angle.sin_cos();
        move |w| {
            let v = sub(w, pivot);
            let c = cross(n, v);
            let d = dot(n, v);
            std::array::from_fn(|i| pivot[i] + v[i] * ca + c[i] * sa + n[i] * d * (1.0 - ca) + t[i])
        }
    }

    fn hand_moved(h: &[f64; 9], m: &impl Fn([f64; 3]) -> [f64; 3]) -> [f64; 9] {
        let pts: Vec<f64> = (0..3)
            .flat_map(|k| m([h[3 * k], h[3 * k + 1], h[3 * k + 2]]))
            .collect();
        std::array::from_fn(|i| pts[i])
    }

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < tol)
    }

    /// Claimed: over grasp(L), grasp(R), touchStick(end 1) the stick lies where Ω saw it until
    /// the left hand has it; by the switch into the touch it is where the left hand's motion
    /// over the handover (a turn about a tilted axis and a move) took it, whatever the right
    /// hand did meanwhile; and a first grasp whose fingers close 6° off turns the stick on the
    /// table about the vertical through the point of its axis nearest the TCP, into the pads'
    /// plane.
    #[test]
    fn the_carried_stick_follows_the_hand_that_holds_it_and_the_jaws_that_close_on_it() {
        let actions =
            [ActionId::GraspL, ActionId::GraspR, ActionId::TouchStickEnd1].map(|a| a.id() as i64);
        let (yaw, length) = (0.4f64, 0.46);
        let (at, ends) = lying([-0.2, 0.5], yaw, length);
        let omega = ends.map(|e| [e[0], e[1]]);
        let grasp = hand(at(0.1), yaw);
        let m = motion([0.3, -0.2, 1.0], 0.8, at(0.1), [0.1, 0.05, 0.2]);
        let switches: Vec<f64> = [
            phi(hand([-0.4, 0.2, 0.5], 0.0), hand([0.4, 0.2, 0.5], 0.0)),
            phi(grasp, hand([0.3, 0.3, 0.4], -0.7)),
            phi(hand_moved(&grasp, &m), hand([0.2, 0.6, 0.3], 2.5)),
        ]
        .concat();
        for k in 0..2 {
            let got = carried_stick(omega, &switches, &actions, k);
            assert!(
                close(got[0], ends[0], 1e-12) && close(got[1], ends[1], 1e-12),
                "phase {k}: {got:?}"
            );
        }
        let got = carried_stick(omega, &switches, &actions, 2);
        // The right hand's fingers at the handover are not across the moved stick, so they
        // turn it by the least angle; the left hand's own motion is checked without that.
        let left_only =
            [ActionId::GraspL, ActionId::TouchL, ActionId::TouchStickEnd1].map(|a| a.id() as i64);
        let carried = carried_stick(omega, &switches, &left_only, 2);
        for e in 0..2 {
            assert!(
                close(carried[e], m(ends[e]), 1e-12),
                "end {}: {:?} against {:?}",
                e + 1,
                carried[e],
                m(ends[e])
            );
        }
        // The right hand's grasp leaves the stick in its pads' plane, its length kept.
        let (_, [_, y, _]) = frame(&hand([0.2, 0.6, 0.3], 2.5));
        let axis = sub(got[0], got[1]);
        assert!(
            dot(unit(axis), y).abs() < 1e-9,
            "the stick is {axis:?} across the pads' y {y:?}"
        );
        assert!((dot(axis, axis).sqrt() - length).abs() < 1e-9);
        // Fingers 6° off on the table: the stick turns 6° about the vertical through its axis
        // point nearest the TCP (at 0.1 m from the centre; the TCP 2 cm off the axis).
        let off = 6f64.to_radians();
        let mut tcp = at(0.1);
        tcp[0] -= 0.02 * yaw.sin();
        tcp[1] += 0.02 * yaw.cos();
        let switches: Vec<f64> = [
            phi(hand([-0.4, 0.2, 0.5], 0.0), hand([0.4, 0.2, 0.5], 0.0)),
            phi(hand(tcp, yaw + off), hand([0.4, 0.2, 0.5], 0.0)),
        ]
        .concat();
        let got = carried_stick(omega, &switches, &actions, 1);
        let turn = motion([0.0, 0.0, 1.0], off, at(0.1), [0.0; 3]);
        for e in 0..2 {
            assert!(
                close(got[e], turn(ends[e]), 1e-9),
                "end {}: {:?} against {:?}",
                e + 1,
                got[e],
                turn(ends[e])
            );
        }
    }

    fn wrap(a: f64) -> f64 {
        (a + PI).rem_euclid(2.0 * PI) - PI
    }

    /// Where the TCP goes for a turn t, and the cost touch_turn minimises (with `reach`).
    fn tcp_at(d: [f64; 3], goal: [f64; 3], t: f64) -> [f64; 3] {
        let (s, c) = t.sin_cos();
        [
            goal[0] - (c * d[0] - s * d[1]),
            goal[1] - (s * d[0] + c * d[1]),
            goal[2] - d[2],
        ]
    }

    fn cost(
        p0: [f64; 3],
        d: [f64; 3],
        goal: [f64; 3],
        arm: usize,
        lever: f64,
        reach: bool,
        t: f64,
    ) -> f64 {
        let p = tcp_at(d, goal, t);
        let far = sub(p, shoulder(arm));
        let out = (dot(far, far).sqrt() - REACH_M).max(0.0);
        (p[0] - p0[0]).powi(2)
            + (p[1] - p0[1]).powi(2)
            + (lever * t).powi(2)
            + if reach { REACH_WEIGHT * out * out } else { 0.0 }
    }

    fn scan(f: impl Fn(f64) -> f64) -> (f64, f64) {
        (0..=36_000)
            .map(|i| -PI + 2.0 * PI * i as f64 / 36_000.0)
            .fold(
                (f64::INFINITY, 0.0),
                |b, t| if f(t) < b.0 { (f(t), t) } else { b },
            )
    }

    /// Claimed: the touch target is the switch pose turned about the vertical through the TCP
    /// and moved so that the held end is at the goal (in 3-D); its turn minimises travel,
    /// (ℓθ)² and the reach penalty, to below every angle of a 0.01° scan; with ℓ = 0 and the
    /// goal near the shoulder the TCP lands on the circle about the goal where it is nearest
    /// its start; with a goal whose least-travel turn leaves the arm's reach, the turn keeps the
    /// TCP within 1 cm of REACH_M.
    #[test]
    fn a_touch_target_puts_the_held_end_on_the_goal_by_a_turn_within_reach() {
        let arm = 1;
        let g = world::scene::GOAL_HEIGHT_M;
        // (TCP at the switch, its yaw, the end's reach along x, the goal): near the shoulder;
        // then a hand out beyond the goal, whose least travel leaves the reach.
        let near = ([0.3, 0.4, 0.05], 2.2, 0.25, [0.2, 0.3, g]);
        let out = ([-0.2, 0.75, 0.05], 0.3, 0.4, [0.0, 0.45, g]);
        for ((p0, yaw, reach, goal), lever) in [
            (near, 0.0),
            (near, TOUCH_TURN_LEVER_M),
            (out, 0.0),
            (out, TOUCH_TURN_LEVER_M),
        ] {
            let yaw: f64 = yaw;
            let h = hand_moved(&hand(p0, yaw), &motion([1.0, 0.2, 0.0], 0.3, p0, [0.0; 3]));
            // The end `reach` from the TCP, lower by 3 cm, 2 cm off the hand's x axis.
            let end = [
                p0[0] + reach * yaw.cos() - 0.02 * yaw.sin(),
                p0[1] + reach * yaw.sin() + 0.02 * yaw.cos(),
                p0[2] - 0.03,
            ];
            let d = sub(end, p0);
            let t = touch_target(&h, arm, end, goal, lever);
            let (from, to) = (frame(&h), frame(&t));
            let got = moved(&from, &to, end);
            assert!(close(got, goal, 1e-12), "lever {lever}: the end at {got:?}");
            for k in 0..3 {
                assert!(
                    (from.1[k][2] - to.1[k][2]).abs() < 1e-12,
                    "lever {lever}: axis {k}"
                );
            }
            let turn = wrap(to.1[0][1].atan2(to.1[0][0]) - from.1[0][1].atan2(from.1[0][0]));
            let (best, _) = scan(|t| cost(p0, d, goal, arm, lever, true, t));
            let c = cost(p0, d, goal, arm, lever, true, turn);
            assert!(
                c <= best + 1e-9,
                "goal {goal:?}, lever {lever}: {c} above the scan's {best}"
            );
            let far = |p: [f64; 3]| dot(sub(p, shoulder(arm)), sub(p, shoulder(arm))).sqrt();
            let (_, free) = scan(|t| cost(p0, d, goal, arm, lever, false, t));
            if far(tcp_at(d, goal, free)) <= REACH_M {
                if lever == 0.0 {
                    let r = d[0].hypot(d[1]);
                    let away = [p0[0] - goal[0], p0[1] - goal[1]];
                    let n = away[0].hypot(away[1]);
                    for i in 0..2 {
                        let want = goal[i] + r * away[i] / n;
                        assert!((t[i] - want).abs() < 1e-6, "{i}: {} against {want}", t[i]);
                    }
                }
            } else {
                let (unbound, bound) = (far(tcp_at(d, goal, free)), far([t[0], t[1], t[2]]));
                assert!(
                    unbound > REACH_M + 0.05,
                    "the case does not test the reach: {unbound}"
                );
                assert!(
                    bound < REACH_M + 0.01,
                    "lever {lever}: the TCP {bound} m from the shoulder ({unbound} without the reach)"
                );
            }
        }
    }

    /// Claimed: a first grasp's target is the heads' hand moved in the plane until its TCP is
    /// on the stick's axis at the point nearest the TCP at the switch, heights and shape kept;
    /// a TCP beyond an end gets the point HANDOVER_END_M from that end.
    #[test]
    fn a_first_grasps_target_is_on_the_axis_nearest_the_hand() {
        let (yaw, length) = (0.6f64, 0.46);
        let (at, ends) = lying([0.1, 0.5], yaw, length);
        let heads = hand([0.4, 0.1, 0.03], 1.0);
        let n = [-yaw.sin(), yaw.cos(), 0.0];
        for (s, want) in [(0.07, 0.07), (-0.5, -(0.5 * length - HANDOVER_END_M))] {
            let tcp =
                std::array::from_fn(|i| at(s)[i] + 0.2 * n[i] + if i == 2 { 0.3 } else { 0.0 });
            let got = first_grasp_target(&heads, tcp, ends);
            let on = at(want);
            assert!(
                (got[0] - on[0]).abs() < 1e-12 && (got[1] - on[1]).abs() < 1e-12,
                "{got:?} against {on:?}"
            );
            for k in 0..3 {
                assert_eq!(got[3 * k + 2], heads[3 * k + 2], "height of point {k}");
                for i in 0..2 {
                    let rel = |h: &[f64]| h[3 * k + i] - h[i];
                    assert!(
                        (rel(&got) - rel(&heads)).abs() < 1e-12,
                        "shape of point {k}"
                    );
                }
            }
        }
    }

    /// Claimed: a first grasp's target beyond REACH_M slides along the stick to the nearest
    /// place within reach, with the hand's heights and shape kept: against a 0.1 mm scan of
    /// the stick (the least slide among places within reach, else the place nearest the
    /// shoulder, both within the end margin), on a stick that runs away from the shoulder (the
    /// hand ends at REACH_M), one whose reachable part is inside the end margin (the hand
    /// stops at the margin) and one out of reach (the axis point nearest the shoulder); a
    /// target within reach comes back as it is.
    #[test]
    fn a_first_grasps_target_is_kept_within_reach_along_the_stick() {
        let arm = 1;
        let sh = shoulder(arm);
        let dist = |p: &[f64]| dot(sub([p[0], p[1], p[2]], sh), sub([p[0], p[1], p[2]], sh)).sqrt();
        let dir = -1.9f64;
        let radial = |r: f64| [sh[0] + r * dir.cos(), sh[1] + r * dir.sin()];
        // (stick centre, its yaw, length, the heads' place along it, what the hand must do).
        let cases = [
            (radial(0.9), dir, 0.8, 0.3, "slide to REACH_M"),
            (radial(1.15), dir, 0.8, 0.3, "stop at the end margin"),
            (radial(1.1), dir + 1.5, 0.5, 0.1, "nearest the shoulder"),
            (radial(0.6), dir, 0.4, 0.05, "unchanged"),
        ];
        for (centre, yaw, length, s0, what) in cases {
            let (at, ends) = lying(centre, yaw, length);
            let n = [-yaw.sin(), yaw.cos(), 0.0];
            let tcp: [f64; 3] = std::array::from_fn(|i| at(s0)[i] + 0.002 * n[i]);
            let heads = hand([tcp[0], tcp[1], 0.03], 0.4 + yaw);
            let got = within_reach(&heads, arm, ends);
            // The scan: the hand slid by t along the stick (end 2 → end 1).
            let lim = 0.5 * length - HANDOVER_END_M;
            let u = unit(sub(ends[0], ends[1]));
            let moved_by = |t: f64| -> [f64; 3] {
                std::array::from_fn(|i| heads[i] + if i < 2 { t * u[i] } else { 0.0 })
            };
            let slides: Vec<f64> = (0..=((2.0 * lim) / 1e-4).round() as usize)
                .map(|i| -lim + 1e-4 * i as f64 - s0)
                .collect();
            let inside: Vec<f64> = slides
                .iter()
                .copied()
                .filter(|&t| dist(&moved_by(t)) <= REACH_M)
                .collect();
            let want = if dist(&heads) <= REACH_M {
                0.0
            } else if let Some(t) = inside
                .iter()
                .copied()
                .min_by(|a, b| a.abs().total_cmp(&b.abs()))
            {
                t
            } else {
                slides
                    .iter()
                    .copied()
                    .min_by(|a, b| dist(&moved_by(*a)).total_cmp(&dist(&moved_by(*b))))
                    .unwrap()
            };
            let slid = (got[0] - heads[0]) * u[0] + (got[1] - heads[1]) * u[1];
            assert!(
                (slid - want).abs() < 1.5e-4,
                "{what}: slid {slid:.5} m, the scan's {want:.5}"
            );
            for k in 0..3 {
                assert_eq!(
                    got[3 * k + 2],
                    heads[3 * k + 2],
                    "{what}: height of point {k}"
                );
                for i in 0..2 {
                    let moved = got[3 * k + i] - heads[3 * k + i];
                    assert!(
                        (moved - slid * u[i]).abs() < 1e-12,
                        "{what}: point {k} moved off the axis"
                    );
                }
            }
            match what {
                "slide to REACH_M" => {
                    assert!(
                        (dist(&got) - REACH_M).abs() < 1e-9,
                        "{what}: {:.6} m",
                        dist(&got)
                    );
                    assert!(slid.abs() > 0.05, "{what}: the case must move the hand");
                }
                "stop at the end margin" => assert!(
                    dist(&got) > REACH_M && (slid + s0 + lim).abs() < 1e-12,
                    "{what}: {:.4} m from the shoulder, at {:.4}",
                    dist(&got),
                    slid + s0
                ),
                "nearest the shoulder" => {
                    assert!(dist(&got) > REACH_M && slid.abs() > 0.01, "{what}")
                }
                _ => assert_eq!(got, heads, "{what}"),
            }
        }
    }

    /// Claimed: a handover holder's target beyond REACH_M moves in the plane straight towards
    /// its shoulder until REACH_M away, heights and the hand's shape kept; one within reach
    /// comes back as it is.
    #[test]
    fn a_holders_target_is_kept_within_reach_towards_its_shoulder() {
        let arm = 0;
        let sh = shoulder(arm);
        let far = hand([sh[0] + 0.7, sh[1] + 0.9, 0.25], 0.3);
        let got = hold_within_reach(&far, arm);
        let d = |h: &[f64]| dot(sub([h[0], h[1], h[2]], sh), sub([h[0], h[1], h[2]], sh)).sqrt();
        assert!(
            (d(&got) - REACH_M).abs() < 1e-12,
            "{:.6} m from the shoulder",
            d(&got)
        );
        let (mx, my) = (got[0] - far[0], got[1] - far[1]);
        // Straight towards the shoulder: the move is along −(p − shoulder) in the plane.
        assert!(
            (mx * 0.9 - my * 0.7).abs() < 1e-12 && mx < -0.1,
            "moved ({mx}, {my})"
        );
        for k in 0..3 {
            assert_eq!(got[3 * k + 2], far[3 * k + 2], "height of point {k}");
            assert!((got[3 * k] - far[3 * k] - mx).abs() < 1e-12);
            assert!((got[3 * k + 1] - far[3 * k + 1] - my).abs() < 1e-12);
        }
        let near = hand([sh[0] + 0.3, sh[1] + 0.4, 0.25], 0.3);
        assert_eq!(hold_within_reach(&near, arm), near);
    }

    /// Claimed: a handover's grasp beyond the grasping arm's reach slides along the stick, as
    /// the holder's target carries it, towards the holder by the least slide within reach, and
    /// no nearer the holder than HANDOVER_GAP_M: against a 0.1 mm scan of the slides (the least
    /// within reach, else the one nearest the shoulder), with the holder's target moved level
    /// and turned about a tilted axis; the hand's pose is the rule's moved along the stick; a
    /// grasp within reach is the rule's.
    #[test]
    fn a_handovers_grasp_is_kept_within_reach_along_the_stick() {
        let (yaw, length) = (std::f64::consts::FRAC_PI_2, 0.8);
        let (at, ends) = lying([0.0, 0.5], yaw, length);
        let switch = hand(at(-0.3), yaw);
        let arm = 1;
        let sh = shoulder(arm);
        let dist = |p: [f64; 3]| dot(sub(p, sh), sub(p, sh)).sqrt();
        let cases = [
            (
                "level",
                motion([0.0, 0.0, 1.0], 0.0, at(-0.3), [0.1, 0.0, 0.15]),
            ),
            (
                "tilted",
                motion([0.3, -0.2, 1.0], 0.3, at(-0.3), [0.1, 0.05, 0.2]),
            ),
            (
                "far",
                motion([0.0, 0.0, 1.0], 0.0, at(-0.3), [-0.6, 0.5, 0.2]),
            ),
        ];
        for (what, m) in cases {
            let target = hand_moved(&switch, &m);
            let plain = handover_target(&switch, &target, ends);
            let got = handover_within_reach(&switch, &target, ends, arm, REACH_M);
            let tcp = |h: &[f64; 9]| [h[0], h[1], h[2]];
            assert!(
                dist(tcp(&plain)) > REACH_M,
                "{what}: the rule's grasp must be beyond reach"
            );
            let x = unit(sub(m(ends[0]), m(ends[1])));
            let along = dot(sub(tcp(&target), tcp(&plain)), x);
            let room = along - along.signum() * HANDOVER_GAP_M;
            let slides: Vec<f64> = (0..=(room.abs() / 1e-4) as usize)
                .map(|i| room.signum() * 1e-4 * i as f64)
                .collect();
            let p = |t: f64| -> [f64; 3] { std::array::from_fn(|i| plain[i] + t * x[i]) };
            let want = slides
                .iter()
                .copied()
                .find(|&t| dist(p(t)) <= REACH_M)
                .unwrap_or_else(|| {
                    slides
                        .iter()
                        .copied()
                        .min_by(|a, b| dist(p(*a)).total_cmp(&dist(p(*b))))
                        .unwrap()
                });
            let slid = dot(sub(tcp(&got), tcp(&plain)), x);
            assert!(
                (slid - want).abs() < 1.5e-4,
                "{what}: slid {slid:.5} m, the scan's {want:.5}"
            );
            for i in 0..9 {
                assert!(
                    (got[i] - plain[i] - slid * x[i % 3]).abs() < 1e-12,
                    "{what}: entry {i} moved off the stick"
                );
            }
            match what {
                "far" => assert!(
                    dist(tcp(&got)) > REACH_M && (slid - room).abs() < 1e-12,
                    "{what}: stops at the gap"
                ),
                _ => assert!(
                    (dist(tcp(&got)) - REACH_M).abs() < 1e-9 && slid.abs() > 0.05,
                    "{what}: {:.6} m after a slide of {slid:.4}",
                    dist(tcp(&got))
                ),
            }
        }
        let near = hand_moved(
            &switch,
            &motion([0.0, 0.0, 1.0], 0.0, at(-0.3), [0.3, -0.45, 0.1]),
        );
        let plain = handover_target(&switch, &near, ends);
        assert!(dist([plain[0], plain[1], plain[2]]) <= REACH_M);
        assert_eq!(
            handover_within_reach(&switch, &near, ends, arm, REACH_M),
            plain
        );
    }

    /// The slide a 0.1 mm scan finds for a grasp at p(t) = p(0) + t·x, `slides` the places
    /// the stick's margins (and a holder's gap) allow: none where the lever to the touched end
    /// (`lever(t)`) is at least `least` already; else the least slide within reach that leaves
    /// it; else, of the places within reach, the one with the longest lever.
    fn lever_scan(
        slides: &[f64],
        within: impl Fn(f64) -> bool,
        lever: impl Fn(f64) -> f64,
        least: f64,
    ) -> f64 {
        if lever(0.0) >= least {
            return 0.0;
        }
        let reachable: Vec<f64> = slides.iter().copied().filter(|&t| within(t)).collect();
        reachable
            .iter()
            .copied()
            .filter(|&t| lever(t) >= least)
            .min_by(|a, b| a.abs().total_cmp(&b.abs()))
            .or_else(|| {
                reachable
                    .iter()
                    .copied()
                    .max_by(|a, b| lever(*a).total_cmp(&lever(*b)))
            })
            .unwrap_or(0.0)
    }

    /// Claimed: a first grasp followed by a touch with the stick slides along it (heights and
    /// turn kept) by the least slide that leaves the touched end at least `least_lever` away,
    /// within reach and the end margin (against a 0.1 mm scan), for either end; the touch
    /// target that follows from the slid grasp is then within REACH_M of the shoulder where
    /// the unslid one is not (up to the few mm of its penalty); a grasp with lever enough is
    /// unchanged; where the lever and the reach conflict, the grasp stays within reach.
    #[test]
    fn a_first_grasp_before_a_touch_leaves_the_lever_the_touch_needs() {
        let arm = 0;
        let sh = shoulder(arm);
        let dist = |p: [f64; 3]| dot(sub(p, sh), sub(p, sh)).sqrt();
        let radial = |r: f64, deg: f64| {
            let a = deg.to_radians();
            [sh[0] + r * a.cos(), sh[1] + r * a.sin()]
        };
        let goal = |r: f64, deg: f64| {
            let g = radial(r, deg);
            [g[0], g[1], world::scene::GOAL_HEIGHT_M]
        };
        // (stick centre, yaw, length, the hand's place along it, touched end, goal, case).
        let cases = [
            (
                radial(0.6, 75.0),
                0.3,
                0.6,
                0.2,
                0,
                goal(1.15, 50.0),
                "slide",
            ),
            (
                radial(0.6, 75.0),
                0.3,
                0.6,
                -0.2,
                1,
                goal(1.15, 50.0),
                "slide",
            ),
            (
                radial(0.6, 75.0),
                0.3,
                0.6,
                -0.2,
                0,
                goal(1.15, 50.0),
                "unchanged",
            ),
            (
                radial(0.75, 75.0),
                0.3,
                0.3,
                0.05,
                0,
                goal(1.4, 50.0),
                "conflict",
            ),
        ];
        for (centre, yaw, length, s0, end, goal, what) in cases {
            let (at, ends) = lying(centre, yaw, length);
            let heads = hand([at(s0)[0], at(s0)[1], 0.03], yaw + 0.1);
            let got = first_grasp_with_lever(&heads, arm, ends, end, goal);
            let u = unit(sub(ends[0], ends[1]));
            let tcp = |t: f64| -> [f64; 3] {
                std::array::from_fn(|i| heads[i] + if i < 2 { t * u[i] } else { 0.0 })
            };
            let half = 0.5 * length;
            let lever = |t: f64| {
                if end == 0 {
                    half - s0 - t
                } else {
                    half + s0 + t
                }
            };
            let lim = half - HANDOVER_END_M;
            let slides: Vec<f64> = (0..=((2.0 * lim) / 1e-4).round() as usize)
                .map(|i| -lim + 1e-4 * i as f64 - s0)
                .collect();
            let least = least_lever(arm, goal);
            let want = lever_scan(&slides, |t| dist(tcp(t)) <= REACH_M, lever, least);
            let slid = (got[0] - heads[0]) * u[0] + (got[1] - heads[1]) * u[1];
            let label = format!("{what} (end {})", end + 1);
            assert!(
                (slid - want).abs() < 1.5e-4,
                "{label}: slid {slid:.5} m, the scan's {want:.5}"
            );
            for k in 0..3 {
                assert_eq!(got[3 * k + 2], heads[3 * k + 2], "{label}: height {k}");
                for i in 0..2 {
                    let moved = got[3 * k + i] - heads[3 * k + i];
                    assert!((moved - slid * u[i]).abs() < 1e-12, "{label}: off the axis");
                }
            }
            // The touch that follows, the stick held where the grasp put the hand.
            let touch = |h: &[f64; 9]| {
                let t = touch_target(h, arm, ends[end], goal, TOUCH_TURN_LEVER_M);
                dist([t[0], t[1], t[2]])
            };
            match what {
                "slide" => {
                    assert!(
                        (lever(slid) - least).abs() < 1e-9 && slid.abs() > 0.05,
                        "{label}: lever {:.4} against {least:.4}",
                        lever(slid)
                    );
                    // touch_turn's reach is a penalty, whose optimum lies a few mm beyond it.
                    assert!(
                        touch(&heads) > REACH_M + 0.02 && touch(&got) <= REACH_M + 0.005,
                        "{label}: the touch's TCP {:.4} m from the shoulder, {:.4} before",
                        touch(&got),
                        touch(&heads)
                    );
                }
                "unchanged" => assert_eq!(got, heads, "{label}"),
                _ => assert!(
                    lever(slid) < least
                        && slid.abs() > 0.01
                        && ((dist(tcp(slid)) - REACH_M).abs() < 1e-9
                            || (slid + s0).abs() > lim - 1e-12),
                    "{label}: slid {slid:.4}, {:.4} m from the shoulder",
                    dist(tcp(slid))
                ),
            }
        }
    }

    /// Claimed: a first grasp before a handover to the other arm and a touch with end e
    /// slides along the stick away from e, by the least slide within its own reach and the
    /// end margin that leaves e the other arm's least_lever and HANDOVER_GAP_M away (against
    /// a 0.1 mm scan), where it is on the far side of the centre from e (the other hand then
    /// grasps between them), or to the edge of its reach where that is short of it; on e's
    /// side, or far enough from it, it is unchanged.
    #[test]
    fn a_first_grasp_before_a_handover_leaves_the_other_hand_its_lever() {
        let arm = 1;
        let sh = shoulder(arm);
        let dist = |p: [f64; 3]| dot(sub(p, sh), sub(p, sh)).sqrt();
        // The stick across the table before the right arm, end 1 towards the left arm.
        let (yaw, length) = (PI, 0.8);
        let (at, ends) = lying([0.3, 0.45], yaw, length);
        // The left arm touches a goal far to its left, the lever it needs 0.5 to 0.8 m.
        let goal = [-1.2, 0.7, world::scene::GOAL_HEIGHT_M];
        let least = least_lever(0, goal) + HANDOVER_GAP_M;
        assert!((0.5..0.8).contains(&least), "the case's lever {least}");
        for (s0, end, what) in [
            (-0.1, 0, "slide"),
            (0.1, 1, "reach"),
            (0.2, 0, "unchanged"),
            (-0.3, 0, "unchanged"),
        ] {
            let heads = hand([at(s0)[0], at(s0)[1], 0.03], yaw);
            let got = first_grasp_before_handover(&heads, arm, ends, end, goal);
            let u = unit(sub(ends[0], ends[1]));
            let tcp = |t: f64| -> [f64; 3] {
                std::array::from_fn(|i| heads[i] + if i < 2 { t * u[i] } else { 0.0 })
            };
            let half = 0.5 * length;
            let lever = |t: f64| {
                if end == 0 {
                    half - s0 - t
                } else {
                    half + s0 + t
                }
            };
            let lim = half - HANDOVER_END_M;
            let slides: Vec<f64> = (0..=((2.0 * lim) / 1e-4).round() as usize)
                .map(|i| -lim + 1e-4 * i as f64 - s0)
                .collect();
            let far_side = lever(0.0) >= half;
            let want = if far_side {
                lever_scan(&slides, |t| dist(tcp(t)) <= REACH_M, lever, least)
            } else {
                0.0
            };
            let slid = (got[0] - heads[0]) * u[0] + (got[1] - heads[1]) * u[1];
            let label = format!("{what} (s {s0}, end {})", end + 1);
            assert!(
                (slid - want).abs() < 1.5e-4,
                "{label}: slid {slid:.5} m, the scan's {want:.5}"
            );
            for k in 0..3 {
                assert_eq!(got[3 * k + 2], heads[3 * k + 2], "{label}: height {k}");
            }
            match what {
                "slide" => assert!(
                    far_side && (lever(slid) - least).abs() < 1e-9 && slid.abs() > 0.05,
                    "{label}: lever {:.4} against {least:.4}",
                    lever(slid)
                ),
                "reach" => assert!(
                    far_side
                        && lever(slid) < least
                        && slid > 0.05
                        && (dist(tcp(slid)) - REACH_M).abs() < 1e-9,
                    "{label}: lever {:.4}, {:.4} m from the shoulder",
                    lever(slid),
                    dist(tcp(slid))
                ),
                _ => assert_eq!(got, heads, "{label}"),
            }
        }
    }

    /// Claimed: a handover's grasp followed by a touch with the end beside it slides along
    /// the carried stick towards the holder by the least slide that leaves the lever
    /// `least_lever` needs, within the grasping arm's reach and HANDOVER_GAP_M short of the
    /// holder (against a 0.1 mm scan); the touch target that follows is then within REACH_M;
    /// a touch with the end beside the holder, whose lever is long, leaves the grasp where
    /// `handover_within_reach` put it; where the gap stops the slide, the grasp stops there.
    #[test]
    fn a_handovers_grasp_before_a_touch_leaves_the_lever_the_touch_needs() {
        let (yaw, length) = (std::f64::consts::FRAC_PI_2, 0.8);
        let (at, ends) = lying([0.0, 0.5], yaw, length);
        let switch = hand(at(-0.3), yaw);
        let arm = 1;
        let sh = shoulder(arm);
        let dist = |p: [f64; 3]| dot(sub(p, sh), sub(p, sh)).sqrt();
        let on_table = |x: f64, y: f64| [x, y, world::scene::GOAL_HEIGHT_M];
        let lift = motion([0.0, 0.0, 1.0], 0.0, at(-0.3), [0.1, -0.2, 0.15]);
        let cases = [
            (0, on_table(0.45, 0.9), "slide"),
            (1, on_table(0.45, 0.9), "unchanged"),
            (0, on_table(0.9, 1.2), "gap"),
        ];
        for (end, goal, what) in cases {
            let target = hand_moved(&switch, &lift);
            let plain = handover_within_reach(&switch, &target, ends, arm, REACH_M);
            let got = handover_with_lever(&switch, &target, ends, arm, end, goal, REACH_M);
            let tcp = |h: &[f64; 9]| [h[0], h[1], h[2]];
            let carried = [lift(ends[0]), lift(ends[1])];
            let x = unit(sub(carried[0], carried[1]));
            let along = |p: [f64; 3]| dot(sub(p, tcp(&plain)), x);
            let (c1, c2, h) = (along(carried[0]), along(carried[1]), along(tcp(&target)));
            // The holder is towards end 2 from the grasp, which the rule put on end 1's side.
            assert!(h < 0.0, "{what}: the holder at {h:.3} along the stick");
            let (lo, hi) = (
                (c2 + HANDOVER_END_M).max(h + HANDOVER_GAP_M),
                c1 - HANDOVER_END_M,
            );
            let slides: Vec<f64> = (0..=((hi - lo) / 1e-4) as usize)
                .map(|i| lo + 1e-4 * i as f64)
                .collect();
            let p = |t: f64| -> [f64; 3] { std::array::from_fn(|i| plain[i] + t * x[i]) };
            let lever = |t: f64| ([c1, c2][end] - t).abs();
            let least = least_lever(arm, goal);
            let want = lever_scan(&slides, |t| dist(p(t)) <= REACH_M, lever, least);
            let slid = dot(sub(tcp(&got), tcp(&plain)), x);
            assert!(
                (slid - want).abs() < 1.5e-4,
                "{what}: slid {slid:.5} m, the scan's {want:.5}"
            );
            for i in 0..9 {
                assert!(
                    (got[i] - plain[i] - slid * x[i % 3]).abs() < 1e-12,
                    "{what}: entry {i} moved off the stick"
                );
            }
            let touch = |h: &[f64; 9]| {
                let t = touch_target(h, arm, carried[end], goal, TOUCH_TURN_LEVER_M);
                dist([t[0], t[1], t[2]])
            };
            match what {
                "slide" => assert!(
                    (lever(slid) - least).abs() < 1e-9
                        && slid < -0.05
                        && touch(&plain) > REACH_M + 0.02
                        && touch(&got) <= REACH_M + 0.005,
                    "{what}: slid {slid:.4}, lever {:.4} against {least:.4}, the touch {:.3} m from the shoulder ({:.3} before)",
                    lever(slid),
                    touch(&got),
                    touch(&plain)
                ),
                "unchanged" => assert_eq!(got, plain, "{what}"),
                _ => assert!(
                    lever(slid) < least && (slid - lo).abs() < 1e-9,
                    "{what}: slid {slid:.4}, the gap's stop {lo:.4}"
                ),
            }
        }
    }

    /// Claimed: a handover's grasping hand goes onto the stick where the holder's target puts
    /// it: with the holder at its grasp 0.1 m from the centre towards end 1 and its target the
    /// switch pose turned about a tilted axis and moved, the target TCP is on the moved stick
    /// HANDOVER_END_M from end 2 (the far side), its x axis along the moved stick towards end
    /// 1, its approach axis perpendicular to it and pointing down; with the holder on end 2's
    /// side, the hand takes end 1's.
    #[test]
    fn a_handovers_target_is_on_the_stick_where_the_holders_target_puts_it() {
        let (yaw, length) = (0.6f64, 0.46);
        let (at, ends) = lying([0.1, 0.5], yaw, length);
        let switch = hand(at(0.1), yaw);
        let m = motion([0.3, -0.2, 1.0], 0.8, at(0.1), [-0.05, 0.1, 0.2]);
        let got = handover_target(&switch, &hand_moved(&switch, &m), ends);
        let (m1, m2) = (m(ends[0]), m(ends[1]));
        let x = unit(sub(m1, m2));
        let want: [f64; 3] = std::array::from_fn(|i| m2[i] + HANDOVER_END_M * x[i]);
        assert!(
            close([got[0], got[1], got[2]], want, 1e-9),
            "TCP {got:?} against {want:?}"
        );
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
        let other = handover_target(&hand(at(-0.1), yaw), &hand(at(-0.1), yaw), ends);
        let want = at(0.5 * length - HANDOVER_END_M);
        assert!(
            close([other[0], other[1], other[2]], want, 1e-9),
            "TCP {other:?} against {want:?}"
        );
    }

    /// Claimed: a grasp target whose x axis points away from the hand's at the switch is
    /// turned half a turn about its approach axis (TCP and back point kept, x now within a
    /// quarter turn of the hand's), and one within a quarter turn is kept as it is.
    #[test]
    fn a_grasp_takes_the_nearer_of_its_targets_half_turns() {
        let now = hand([0.3, 0.4, 0.2], 0.3);
        let yaw_of = |h: &[f64; 9]| {
            let x = frame(h).1[0];
            x[1].atan2(x[0])
        };
        let gap = |a: f64, b: f64| (a - b + PI).rem_euclid(2.0 * PI) - PI;
        for (yaw, turned) in [(0.3 + 2.0, true), (0.3 - 1.8, true), (0.3 + 1.2, false)] {
            let target = hand([0.5, 0.1, 0.1], yaw);
            let got = nearer_half_turn(target, &now);
            assert_eq!(got[..6], target[..6], "yaw {yaw}: TCP and back point");
            let (f, t) = (frame(&got).1, frame(&target).1);
            assert!(close(f[2], t[2], 1e-12), "yaw {yaw}: approach axis");
            let left = gap(yaw_of(&got), yaw_of(&now)).abs();
            if turned {
                assert!(
                    gap(yaw_of(&got), yaw_of(&target) + PI).abs() < 1e-9 && left < 0.5 * PI,
                    "yaw {yaw}: turned to {} ({left} from the hand's)",
                    yaw_of(&got)
                );
            } else {
                assert_eq!(got, target, "yaw {yaw}");
            }
        }
    }
}
