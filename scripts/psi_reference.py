#!/usr/bin/env python3
"""A PyTorch re-implementation of the energy network psi, checked against tampkit's.

Usage: psi_reference.py CHECKPOINT PROBE

CHECKPOINT: a model checkpoint written by tampkit (safetensors, PyTorch-style names; psi is
`psi.0`, `psi.2`, ... of an nn.Sequential of Linear and Softplus layers, f(phi, c), and an
anchored psi has `psi.target`, a Linear from c to phi*(c): psi = f(phi, c) - f(phi*(c), c)).
PROBE: a safetensors file with `phi` (B x 18), `c` (B x n_c) and `psi` (B x n_E), the output
tampkit computed for them, and optionally `target_gain` (a scalar, the train setting kappa)
and `hand_rows` (a scalar, 1 for the train setting target_rows = "hand") or `pose_lever` (a
scalar, the train setting turn_lever where target_rows = "pose", 0 otherwise): with kappa > 0
an anchored psi ends in more rows, sqrt(kappa) * (x - x*) for the two TCPs (rows 0-2 and 9-11
of phi) and those of phi*(c), or for all 18 rows of phi with hand_rows = 1, or per hand the
TCP's offset and the approach and finger directions ((point - TCP) / 0.1 and / 0.05) less
phi*'s normalised, times the lever, with pose_lever > 0. With `rigid_anchor` = 1 (the train
setting), phi*(c) is first made a rigid hand's: per hand the TCP, the approach axis from the
point 0.1 m back to the TCP, the finger axis orthogonalised against it, the points put back at
0.1 and 0.05 m. With `rigid_targets` (a bit mask of the train settings target_rigid, 1,
target_rigid_handover, 2, target_rigid_grasp, 4, target_rigid_reach, 8, and
target_rigid_reach_handover, 16, target_rigid_lever, 32, target_rigid_follow, 64,
target_rigid_lever_ahead, 128, target_rigid_hold_turn, 256, target_rigid_half_turn, 512), c holds phi at
the switch and the carried stick's ends in 3-D (18 + 6 entries after the points), and a touch
with the held stick (with 2 a handover's grasping hand, with 4 a first grasp's) takes the
rigid target of learn::rigid, re-implemented here (`touch_target`, `handover_target`,
`first_grasp_target`); with 8 a first grasp's target is then kept within reach
(`within_reach`), with 16 a handover's holder and grasping hand (`hold_within_reach`,
`handover_within_reach`); with 32 c holds the next phase's action (7 entries before the
phase's one-hot), and a grasp before a touch with the stick slides along it until it leaves
the touch its lever (`first_grasp_with_lever`, `handover_with_lever`); with 64 a handover's
grasping hand takes the stick where the holder's rows of phi hold it, in place of the
holder's target; with 128 c also holds the action after the next (7 more), and a first grasp
before a handover and a touch keeps the other hand its lever (`first_grasp_before_handover`);
with 256 a handover's holder keeps its hand's turn at the switch and takes only its target's
TCP (`hold_turn`); with 512 (target_rigid_half_turn) a handover's grasping hand takes its
target or the same grasp half a turn about its approach axis, whichever has its x axis nearer
the hand's at the switch (`nearer_half_turn`). `handover_reach` (a scalar, the train setting target_handover_reach; 0.85
if absent) is how far from its shoulder a handover's grasping hand may take the stick.

Prints every tensor of the checkpoint as `name shape` (one per line, sorted), then the largest
difference between this module's psi and tampkit's; exits 1 if it is above 1e-5.
"""
import math
import sys

import torch
from safetensors.torch import load_file


def psi_module(state):
    """nn.Sequential(Linear, Softplus, ..., Linear) from the checkpoint's psi.* tensors."""
    layers = sorted(
        {int(k.split(".")[1]) for k in state if k.startswith("psi.") and k.split(".")[1].isdigit()}
    )
    mods = []
    for i, idx in enumerate(layers):
        w = state[f"psi.{idx}.weight"]
        lin = torch.nn.Linear(w.shape[1], w.shape[0], dtype=w.dtype)
        mods.append(lin)
        if i + 1 < len(layers):
            mods.append(torch.nn.Softplus())
    net = torch.nn.Sequential(*mods)
    net.load_state_dict(
        {k[len("psi."):]: v for k, v in state.items() if k.startswith("psi.") and k.split(".")[1].isdigit()}
    )
    return net


def linear(state, name):
    w = state[f"{name}.weight"]
    lin = torch.nn.Linear(w.shape[1], w.shape[0], dtype=w.dtype)
    lin.load_state_dict({"weight": w, "bias": state[f"{name}.bias"]})
    return lin


TOUCH_TURN_LEVER_M = 0.3
HANDOVER_END_M = 0.05
GOAL_HEIGHT_M = 0.02
ACTIONS = 6


def unit(v):
    return v / v.norm().clamp_min(1e-12)


def hand_frame(hand):
    """TCP and axes x, y, z of a hand's three points (TCP, 0.1 m back along z, 0.05 m along y)."""
    p = hand[0:3]
    z = unit(p - hand[3:6])
    y = hand[6:9] - p
    y = unit(y - (y @ z) * z)
    return p, torch.linalg.cross(y, z), y, z


REACH_M = 0.85
REACH_WEIGHT = 100.0
SHOULDERS = ((-0.4, -0.3, 0.333), (0.4, -0.3, 0.333))


def touch_turn(p0, d, goal, shoulder, lever):
    """argmin over theta of the plane travel of p* = goal - R(theta) d from p0, (lever theta)^2
    and REACH_WEIGHT max(0, |p* - shoulder| - REACH_M)^2: a 0.5 degree grid, then golden-section
    search within a step of its best point."""
    p0, d, goal = p0.tolist(), d.tolist(), goal.tolist()

    def cost(t):
        c, s = math.cos(t), math.sin(t)
        p = (goal[0] - (c * d[0] - s * d[1]), goal[1] - (s * d[0] + c * d[1]), goal[2] - d[2])
        out = max(math.dist(p, shoulder) - REACH_M, 0.0)
        return (p[0] - p0[0]) ** 2 + (p[1] - p0[1]) ** 2 + (lever * t) ** 2 + REACH_WEIGHT * out * out

    step = 2 * math.pi / 720
    best, best_t = math.inf, 0.0
    for i in range(721):
        t = -math.pi + step * i
        c = cost(t)
        if c < best:
            best, best_t = c, t
    lo, hi = max(best_t - step, -math.pi), min(best_t + step, math.pi)
    g = 0.5 * (math.sqrt(5) - 1)
    for _ in range(40):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if cost(a) < cost(b):
            hi = b
        else:
            lo = a
    return 0.5 * (lo + hi)


def touch_target(hand, arm, end, goal):
    """The holder turned about the vertical and moved so that the held end is at the goal."""
    p0 = hand[0:3]
    d = end - p0
    theta = touch_turn(p0, d, goal, SHOULDERS[arm], TOUCH_TURN_LEVER_M)
    c, s = math.cos(theta), math.sin(theta)
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=hand.dtype)
    tcp = goal - rot @ d
    return torch.cat([tcp + rot @ (hand[3 * k:3 * k + 3] - p0) for k in range(3)])


def first_grasp_target(heads, switch_tcp, e1, e2):
    """The heads' hand moved in the plane onto the axis point nearest the TCP at the switch."""
    centre = 0.5 * (e1 + e2)
    axis = (e1 - e2)[:2]
    lim = max(0.5 * axis.norm().item() - HANDOVER_END_M, 0.0)
    u = axis / axis.norm().clamp_min(1e-12)
    s = min(max(((switch_tcp[:2] - centre[:2]) @ u).item(), -lim), lim)
    shift = centre[:2] + s * u - heads[:2]
    out = heads.clone()
    for k in range(3):
        out[3 * k:3 * k + 2] += shift
    return out


def within_reach(hand, arm, e1, e2):
    """A first grasp's hand beyond REACH_M from its shoulder slid along the stick (in the
    plane) to the nearest place within it, HANDOVER_END_M from the ends at most, or to the one
    nearest the shoulder where none is within reach."""
    sh = torch.tensor(SHOULDERS[arm], dtype=hand.dtype)
    w = hand[0:3] - sh
    if w.norm().item() <= REACH_M:
        return hand
    axis = (e1 - e2)[:2]
    u = axis / axis.norm().clamp_min(1e-12)
    lim = max(0.5 * axis.norm().item() - HANDOVER_END_M, 0.0)
    s0 = ((hand[:2] - 0.5 * (e1 + e2)[:2]) @ u).item()
    # The slides t within reach solve |w + t u|^2 <= REACH_M^2 (u in the plane).
    b, ww = (w[:2] @ u).item(), (w @ w).item()
    disc = b * b - ww + REACH_M ** 2
    if disc < 0:
        t = -b
    else:
        roots = (-b - math.sqrt(disc), -b + math.sqrt(disc))
        t = min(roots, key=abs)
    slide = min(max(s0 + t, -lim), lim) - s0
    out = hand.clone()
    for k in range(3):
        out[3 * k:3 * k + 2] += slide * u
    return out


HANDOVER_GAP_M = 0.1


def least_slide(b, ww, reach=REACH_M):
    """The least t with |w + t u| <= reach (b = w.u, ww = |w|^2 > reach^2), or the t
    nearest the shoulder where there is none."""
    disc = b * b - ww + reach ** 2
    if disc < 0:
        return -b
    return min((-b - math.sqrt(disc), -b + math.sqrt(disc)), key=abs)


def hold_within_reach(hand, arm):
    """A holder's target beyond REACH_M moved in the plane straight towards its shoulder."""
    sh = torch.tensor(SHOULDERS[arm], dtype=hand.dtype)
    w = hand[0:3] - sh
    if w.norm().item() <= REACH_M:
        return hand
    keep = math.sqrt(max(REACH_M ** 2 - w[2].item() ** 2, 0.0)) / max(w[:2].norm().item(), 1e-12)
    out = hand.clone()
    for k in range(3):
        out[3 * k:3 * k + 2] -= (1.0 - keep) * w[:2]
    return out


def hold_turn(hand, switch):
    """The holder's hand turned as at the switch, its TCP at `hand`'s: the switch's points
    translated."""
    return switch - switch[0:3].repeat(3) + hand[0:3].repeat(3)


def nearer_half_turn(target, now):
    """A grasp's target, or the same grasp half a turn about its approach axis (the finger
    point mirrored through the TCP) where the target's x axis points away from the hand's at
    the switch."""
    if hand_frame(target)[1] @ hand_frame(now)[1] >= 0.0:
        return target
    out = target.clone()
    out[6:9] = 2.0 * target[0:3] - target[6:9]
    return out


def handover_within_reach(holder_switch, holder_target, e1, e2, arm, reach):
    """handover_target slid along the carried stick towards the holder to within `reach` of
    the grasping arm's shoulder, no nearer the holder than HANDOVER_GAP_M."""
    out = handover_target(holder_switch, holder_target, e1, e2)
    sh = torch.tensor(SHOULDERS[arm], dtype=out.dtype)
    w = out[0:3] - sh
    if w.norm().item() <= reach:
        return out
    p0, *r0 = hand_frame(holder_switch)
    p1, *r1 = hand_frame(holder_target)
    r0, r1 = torch.stack(r0, 1), torch.stack(r1, 1)
    m1, m2 = (p1 + r1 @ (r0.T @ (e - p0)) for e in (e1, e2))
    x = unit(m1 - m2)
    along = ((p1 - out[0:3]) @ x).item()
    room = along - math.copysign(HANDOVER_GAP_M, along)
    room = room if room * along > 0 else 0.0
    t = min(max(least_slide((w @ x).item(), (w @ w).item(), reach), min(room, 0.0)), max(room, 0.0))
    return out + t * torch.cat([x, x, x])


LEVER_MARGIN_M = 0.05


def least_lever(arm, goal):
    """The lever from the grasp to the touched end that holds the end on the goal within
    REACH_M of the shoulder (the TCP at the goal's height), and LEVER_MARGIN_M more."""
    w = goal - torch.tensor(SHOULDERS[arm], dtype=goal.dtype)
    rho = math.sqrt(max(REACH_M ** 2 - w[2].item() ** 2, 0.0))
    return w[:2].norm().item() - rho + LEVER_MARGIN_M


def lever_slide(w, x, lo, hi, end, lever, reach=REACH_M):
    """The least slide t of a grasp at w from the shoulder along x, within [lo, hi] and
    `reach`, that leaves the end (at `end` along x) `lever` away; 0 where it is already; the
    reachable place nearest that where none does; 0 where none is reachable."""
    b_lo, b_hi = (-math.inf, end - lever) if end > 0 else (end + lever, math.inf)
    if b_lo <= 0.0 <= b_hi:
        return 0.0
    b, ww = (w @ x).item(), (w @ w).item()
    disc = b * b - ww + reach ** 2
    if disc < 0:
        return 0.0
    r_lo, r_hi = max(-b - math.sqrt(disc), lo), min(-b + math.sqrt(disc), hi)
    if r_lo > r_hi:
        return 0.0
    a, z = max(r_lo, b_lo), min(r_hi, b_hi)
    if a <= z:
        return min(max(0.0, a), z)
    return r_lo if end > 0 else r_hi


def first_grasp_with_lever(hand, arm, e1, e2, end, goal, lever=None, far_side_only=False):
    """A first grasp slid in the plane along the stick until the touched end is least_lever
    away (within reach, HANDOVER_END_M from the ends); `lever` in its place if given, and with
    far_side_only a grasp on the touched end's side of the centre unchanged."""
    axis = (e1 - e2)[:2]
    u = axis / axis.norm().clamp_min(1e-12)
    half = 0.5 * axis.norm().item()
    lim = max(half - HANDOVER_END_M, 0.0)
    s0 = ((hand[:2] - 0.5 * (e1 + e2)[:2]) @ u).item()
    w = hand[0:3] - torch.tensor(SHOULDERS[arm], dtype=hand.dtype)
    u3 = torch.cat([u, torch.zeros(1, dtype=u.dtype)])
    to_end = half - s0 if end == 0 else -half - s0
    if far_side_only and abs(to_end) < half:
        return hand
    lever = least_lever(arm, goal) if lever is None else lever
    t = lever_slide(w, u3, -lim - s0, lim - s0, to_end, lever)
    return hand + t * torch.cat([u3, u3, u3])


def first_grasp_before_handover(hand, arm, e1, e2, end, goal):
    """A first grasp before the other hand takes the stick and touches with `end`: on the far
    side of the centre from that end, it keeps least_lever of the other arm and
    HANDOVER_GAP_M from it."""
    lever = least_lever(1 - arm, goal) + HANDOVER_GAP_M
    return first_grasp_with_lever(hand, arm, e1, e2, end, goal, lever, True)


def handover_with_lever(holder_switch, holder_target, e1, e2, arm, end, goal, reach):
    """handover_within_reach slid along the carried stick until the touched end is
    least_lever away, HANDOVER_GAP_M short of the holder, HANDOVER_END_M from the ends."""
    out = handover_within_reach(holder_switch, holder_target, e1, e2, arm, reach)
    p0, *r0 = hand_frame(holder_switch)
    p1, *r1 = hand_frame(holder_target)
    r0, r1 = torch.stack(r0, 1), torch.stack(r1, 1)
    m1, m2 = (p1 + r1 @ (r0.T @ (e - p0)) for e in (e1, e2))
    x = unit(m1 - m2)
    g = out[0:3]
    c1, c2, h = ((m1 - g) @ x).item(), ((m2 - g) @ x).item(), ((p1 - g) @ x).item()
    lo, hi = c2 + HANDOVER_END_M, c1 - HANDOVER_END_M
    if h > 0:
        hi = min(hi, h - HANDOVER_GAP_M)
    else:
        lo = max(lo, h + HANDOVER_GAP_M)
    w = g - torch.tensor(SHOULDERS[arm], dtype=g.dtype)
    t = lever_slide(w, x, lo, hi, (c1, c2)[end], least_lever(arm, goal), reach)
    return out + t * torch.cat([x, x, x])


def handover_target(holder_switch, holder_target, e1, e2):
    """On the stick where the holder's target carries it, HANDOVER_END_M from the far end."""
    p0, *r0 = hand_frame(holder_switch)
    p1, *r1 = hand_frame(holder_target)
    r0, r1 = torch.stack(r0, 1), torch.stack(r1, 1)
    m1, m2 = (p1 + r1 @ (r0.T @ (e - p0)) for e in (e1, e2))
    x = unit(m1 - m2)
    s1 = (p0 - 0.5 * (e1 + e2)) @ unit(e1 - e2)
    s2 = -math.copysign(1.0, s1) * max(0.5 * (m1 - m2).norm().item() - HANDOVER_END_M, 0.0)
    tcp = 0.5 * (m1 + m2) + s2 * x
    down = torch.tensor([0.0, 0.0, -1.0], dtype=x.dtype)
    z = unit(down - (down @ x) * x)
    y = torch.linalg.cross(z, x)
    return torch.cat([tcp, tcp - 0.1 * z, tcp + 0.05 * y])


def with_rigid_targets(t, c, n_c, kinds, phi=None, reach=REACH_M):
    """t with the rigid rows of learn::energy::Energy::with_rigid_targets: c holds, after the
    points, phi at the switch (18) and the carried stick's ends in 3-D (6)."""
    t = t.clone()
    goal = c[:, n_c:n_c + 2]
    switch = c[:, n_c + 12:n_c + 30]
    ends = c[:, n_c + 30:n_c + 36].reshape(-1, 2, 3)
    heads = t.clone()
    g3 = torch.cat([goal, torch.full((goal.shape[0], 1), GOAL_HEIGHT_M, dtype=c.dtype)], 1)
    # With 32, the next phase's touch with the stick: its end (0, 1), or None.
    blocks = (1 if kinds & 32 else 0) + (1 if kinds & 32 and kinds & 128 else 0)
    at = -3 * ACTIONS - blocks * (ACTIONS + 1)
    nexts = c[:, at:at + ACTIONS + 1].argmax(1).tolist() if blocks else [None] * c.shape[0]
    afters = c[:, at + ACTIONS + 1:at + 2 * (ACTIONS + 1)].argmax(1).tolist() if blocks == 2 \
        else [None] * c.shape[0]
    levers = [n - 4 if n in (4, 5) else None for n in nexts]
    for row, s in enumerate(c[:, -3 * ACTIONS:].argmax(1).tolist()):
        action, holder = s % ACTIONS, s // ACTIONS - 1
        lever = levers[row]
        if holder < 0:
            if kinds & 12 and action in (2, 3):
                hand = action - 2
                target = heads[row, 9 * hand:9 * hand + 9]
                if kinds & 4:
                    target = first_grasp_target(
                        target, switch[row, 9 * hand:9 * hand + 3], ends[row, 0], ends[row, 1])
                if kinds & 8:
                    target = within_reach(target, hand, ends[row, 0], ends[row, 1])
                if lever is not None:
                    target = first_grasp_with_lever(
                        target, hand, ends[row, 0], ends[row, 1], lever, g3[row])
                elif nexts[row] in (2, 3) and nexts[row] - 2 != hand and afters[row] in (4, 5):
                    target = first_grasp_before_handover(
                        target, hand, ends[row, 0], ends[row, 1], afters[row] - 4, g3[row])
                t[row, 9 * hand:9 * hand + 9] = target
            continue
        if kinds & 1 and action in (4, 5):
            g = torch.cat([goal[row], torch.tensor([GOAL_HEIGHT_M], dtype=c.dtype)])
            t[row, 9 * holder:9 * holder + 9] = touch_target(
                switch[row, 9 * holder:9 * holder + 9], holder, ends[row, action - 4], g)
        elif kinds & 2 and action in (2, 3) and action - 2 != holder:
            hand = action - 2
            sw, hold = switch[row, 9 * holder:9 * holder + 9], heads[row, 9 * holder:9 * holder + 9]
            if kinds & 16:
                hold = hold_within_reach(hold, holder)
                if kinds & 256:
                    hold = hold_turn(hold, sw)
                t[row, 9 * holder:9 * holder + 9] = hold
                if kinds & 64 and phi is not None:
                    hold = phi[row, 9 * holder:9 * holder + 9]
                if lever is not None:
                    t[row, 9 * hand:9 * hand + 9] = handover_with_lever(
                        sw, hold, ends[row, 0], ends[row, 1], hand, lever, g3[row], reach)
                else:
                    t[row, 9 * hand:9 * hand + 9] = handover_within_reach(
                        sw, hold, ends[row, 0], ends[row, 1], hand, reach)
            else:
                t[row, 9 * hand:9 * hand + 9] = handover_target(sw, hold, ends[row, 0], ends[row, 1])
            if kinds & 512:
                t[row, 9 * hand:9 * hand + 9] = nearer_half_turn(
                    t[row, 9 * hand:9 * hand + 9], switch[row, 9 * hand:9 * hand + 9])
    return t


def target_module(state, action=0, rigid_targets=0, handover_reach=REACH_M):
    """phi*(c) of an anchored psi, or None. With `psi.points` (the train setting
    target_points), c ends in six table-plane points (x, y) and each hand of phi* is shifted
    in the plane by a combination of them, its weights a Linear on c's first n_c entries;
    with `psi.affine` (affine_points) instead, each hand's TCP is put at an affine
    combination of them."""
    if "psi.target.weight" not in state:
        return None
    head = linear(state, "psi.target")
    # With the phase's one-hot (the probe's target_action: its width, 6 of the action or 18
    # of the action and the stick's holder), the heads read c's first n_c entries and its
    # last `action`.
    n_c = head.in_features - action

    def head_input(c):
        return torch.cat([c[:, :n_c], c[:, -action:]], dim=1) if action else c[:, :n_c]

    affine = "psi.affine.weight" in state
    if not affine and "psi.points.weight" not in state:
        return lambda c, phi=None: head(head_input(c))
    weights = linear(state, "psi.affine" if affine else "psi.points")

    def target(c, phi=None):
        own, b = head_input(c), c.shape[0]
        alpha = weights(own).reshape(b, 2, 6)
        points = c[:, n_c:n_c + 12].reshape(b, 6, 2)
        base = head(own)
        if affine:
            # Each hand's TCP at its own TCP at the switch (points 4, 5) plus
            # beta . (P_j - P_own); the head keeps only heights and the hand's shape.
            tcps = points[:, 4:6, :]
            tcp = torch.stack(
                [tcps[:, h] + (alpha[:, h, :, None] * (points - tcps[:, h:h + 1])).sum(1)
                 for h in (0, 1)], dim=1)
            shift = tcp - base.reshape(b, 2, 9)[:, :, 0:2]
        else:
            shift = alpha @ points
        shift = torch.cat([shift, torch.zeros(b, 2, 1, dtype=c.dtype)], dim=2)
        t = base + shift.unsqueeze(2).expand(b, 2, 3, 3).reshape(b, 18)
        if not rigid_targets:
            return t
        return with_rigid_targets(t, c, n_c, rigid_targets, phi, handover_reach)

    return target


def pose_rows(phi, t, lever):
    """Per hand: the TCP's offset from the target's, then the approach and finger directions of
    phi (its points 0.1 and 0.05 m from the TCP) less the target's normalised, times the lever."""
    parts = []
    for arm in (0, 1):
        b = 9 * arm
        tcp, ttcp = phi[:, b:b + 3], t[:, b:b + 3]
        parts.append(tcp - ttcp)
        for point, dist in ((3, 0.1), (6, 0.05)):
            want = t[:, b + point:b + point + 3] - ttcp
            want = want / want.norm(dim=1, keepdim=True).clamp_min(1e-9)
            parts.append(lever * ((phi[:, b + point:b + point + 3] - tcp) / dist - want))
    return torch.cat(parts, dim=1)


def rigid_hands(t):
    """phi*'s points per hand made a rigid hand's, as learn::energy::rigid_hands."""
    parts = []
    for arm in (0, 1):
        b = 9 * arm
        tcp = t[:, b:b + 3]
        z = tcp - t[:, b + 3:b + 6]
        z = z / z.norm(dim=1, keepdim=True).clamp_min(1e-9)
        y = t[:, b + 6:b + 9] - tcp
        y = y - z * (y * z).sum(1, keepdim=True)
        y = y / y.norm(dim=1, keepdim=True).clamp_min(1e-9)
        parts += [tcp, tcp - 0.1 * z, tcp + 0.05 * y]
    return torch.cat(parts, dim=1)


def main():
    state = load_file(sys.argv[1])
    for name in sorted(state):
        print(name, "x".join(str(d) for d in state[name].shape))
    probe = load_file(sys.argv[2])
    phi, c = probe["phi"], probe["c"]
    action = int(probe["target_action"].item()) if "target_action" in probe else 0
    kinds = int(probe["rigid_targets"].item()) if "rigid_targets" in probe else 0
    reach = probe["handover_reach"].item() if "handover_reach" in probe else REACH_M
    net, target = psi_module(state), target_module(state, action, kinds, reach)
    with torch.no_grad():
        out = net(torch.cat([phi, c], dim=1))
        if target is not None:
            rigid = "rigid_anchor" in probe and probe["rigid_anchor"].item() > 0
            anchor = rigid_hands(target(c, phi)) if rigid else target(c, phi)
            out = out - net(torch.cat([anchor, c], dim=1))
            kappa = probe["target_gain"].item() if "target_gain" in probe else 0.0
            if kappa > 0:
                hand = "hand_rows" in probe and probe["hand_rows"].item() > 0
                lever = probe["pose_lever"].item() if "pose_lever" in probe else 0.0
                t = anchor
                if lever > 0:
                    out = torch.cat([out, kappa**0.5 * pose_rows(phi, t, lever)], dim=1)
                else:
                    rows = list(range(phi.shape[1])) if hand else [0, 1, 2, 9, 10, 11]
                    out = torch.cat([out, kappa**0.5 * (phi - t)[:, rows]], dim=1)
    print("anchored" if target is not None else "plain")
    diff = (out - probe["psi"]).abs().max().item()
    print(f"max |psi - tampkit psi| = {diff:.3e}")
    return 0 if diff <= 1e-5 else 1


if __name__ == "__main__":
    sys.exit(main())
