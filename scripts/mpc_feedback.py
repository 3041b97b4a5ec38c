#!/usr/bin/env python3
"""How time-varying is the MPC's feedback? Least-squares fits of one skeleton's noisy steps.

Usage: mpc_feedback.py MPC_ARTIFACT_DIR [SPLIT SCENE SKELETON]

Reads the transitions of the completed rollouts of one (split, scene, skeleton) of an `mpc`
artifact (by default the first with the most) and fits Δq** = q_t** − q_{t−1} by ordinary
least squares on q_{t−1} in five model classes, printing for each its residual as a fraction of Σ‖Δq**‖² and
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


COLUMNS = ["split", "scene", "skeleton", "rollout", "t", "q_prev", "dq"]


def main():
    if len(sys.argv) not in (2, 5):
        sys.exit(__doc__)
    art = sys.argv[1]
    table = pq.read_table(sorted(glob.glob(f"{art}/transitions/*.parquet")), columns=COLUMNS)
    done = pq.read_table(sorted(glob.glob(f"{art}/rollouts/*.parquet")),
                         columns=["split", "scene", "skeleton", "rollout", "completed"]).to_pylist()
    # Completed rollouts only: one that stopped early would leave its last steps with fewer
    # samples, which the per-step fit matches more closely.
    complete = {(r["split"], r["scene"], r["skeleton"]): set() for r in done}
    for r in done:
        if r["completed"]:
            complete[(r["split"], r["scene"], r["skeleton"])].add(r["rollout"])
    if len(sys.argv) == 5:
        key = (sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
        if not complete.get(key):
            sys.exit(f"{art}: no completed rollouts of {key}")
    else:
        key = max(sorted(complete), key=lambda k: len(complete[k]))
    keys = table.select(["split", "scene", "skeleton", "rollout"]).to_pylist()
    g = [table.slice(i, 1).to_pylist()[0] for i, r in enumerate(keys)
         if (r["split"], r["scene"], r["skeleton"]) == key and r["rollout"] in complete[key]]
    q = np.array([r["q_prev"] for r in g])
    dq = np.array([r["dq"] for r in g])
    t = np.array([r["t"] for r in g])
    steps = np.unique(t)
    print(f"{key}: {len(complete[key])} completed rollouts, {len(g)} steps, {len(steps)} per rollout")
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
