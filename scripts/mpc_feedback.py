#!/usr/bin/env python3
"""How time-varying is the MPC's feedback? Least-squares fits of one skeleton's noisy steps.

Usage: mpc_feedback.py MPC_ARTIFACT_DIR [SPLIT SCENE SKELETON]

Reads the transitions of one (split, scene, skeleton) of an `mpc` artifact (by default the
first with the most rollouts) and fits Δq** = q_t** − q_{t−1} by ordinary least squares on
q_{t−1} in five model classes, printing for each its residual as a fraction of Σ‖Δq**‖² and
its number of coefficients per joint:

- a per-step offset a_t (the nominal path's steps, no feedback);
- a time-invariant affine feedback a + K q;
- a time-invariant quadratic in q;
- a per-step offset and one shared gain, a_t + K q;
- a per-step affine feedback a_t + K_t q (the MPC's local form around the path: its one-step
  problem has a quadratic V_{t+1} around x*_{t+1}).

A residual near zero for the last class and far from it for the time-invariant ones says the
steps are a feedback whose gains change along the phase, which a controller of q alone (the
paper's π(q, c_k)) can only average. The per-step class has 1 + 14 coefficients at each step
for that step's samples, one per rollout: with 20 rollouts it would leave about 5/20 of the
variance of targets unrelated to q.
"""
import glob
import sys

import numpy as np
import pyarrow.parquet as pq


def main():
    art = sys.argv[1]
    rows = pq.read_table(sorted(glob.glob(f"{art}/transitions/*.parquet"))).to_pylist()
    groups = {}
    for r in rows:
        groups.setdefault((r["split"], r["scene"], r["skeleton"]), []).append(r)
    if len(sys.argv) > 4:
        key = (sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
        if key not in groups:
            sys.exit(f"{art}: no transitions of {key}")
    else:
        key = max(sorted(groups), key=lambda k: len({r["rollout"] for r in groups[k]}))
    g = groups[key]
    q = np.array([r["q_prev"] for r in g])
    dq = np.array([r["dq"] for r in g])
    t = np.array([r["t"] for r in g])
    steps = np.unique(t)
    print(f"{key}: {len({r['rollout'] for r in g})} rollouts, {len(g)} steps, {len(steps)} per rollout at most")
    onehot = (t[:, None] == steps[None]).astype(float)
    ones = np.ones((len(q), 1))
    quad = np.hstack([ones, q] + [q[:, [i]] * q[:, i:] for i in range(q.shape[1])])
    classes = [
        ("per-step offset a_t", onehot),
        ("time-invariant affine a + K q", np.hstack([ones, q])),
        ("time-invariant quadratic in q", quad),
        ("per-step offset, shared gain a_t + K q", np.hstack([onehot, q])),
        ("per-step affine a_t + K_t q", np.hstack([onehot] + [onehot[:, [k]] * q for k in range(len(steps))])),
    ]
    scale = np.square(dq).sum()
    for name, x in classes:
        coef, *_ = np.linalg.lstsq(x, dq, rcond=None)
        res = np.square(x @ coef - dq).sum() / scale
        print(f"  {name:42s} residual {res:.2e} of Σ‖Δq**‖² ({1 / res:8.1f}× below it), {x.shape[1]} coefficients per joint")


if __name__ == "__main__":
    main()
