#!/usr/bin/env python3
"""The LGP feasibility table of an `lgp` artifact beside the paper's test set, and solve times.

usage: .venv/bin/python scripts/lgp_table.py <store>/lgp/<key>   (or an --out DIR/lgp link)
"""
import glob
import os
import statistics
import sys

import pyarrow.parquet as pq

PAPER = {1: (1048, 2000), 2: (1807, 4000), 3: (1824, 4000)}  # feasible / skeletons, test set


def main(d):
    files = sorted(glob.glob(os.path.join(d, "solutions", "*.parquet")))
    sol = [pq.read_table(f, columns=["length", "feasible", "status"]).to_pylist() for f in files]
    rows = [r for t in sol for r in t]
    times = [r for f in sorted(glob.glob(os.path.join(d, "solve_times", "*.parquet"))) for r in pq.read_table(f).to_pylist()]
    scenes = len(rows) // 10 if rows else 0
    print(f"{len(rows)} solutions ({scenes} scenes × 10 skeletons) from {len(files)} shards")
    print(f"{'K':>2} {'feasible':>10} {'rate':>7} {'paper':>7} {'diff pp':>8} {'median ms':>10} {'p90 ms':>8} {'failures':>9}")
    for k in (1, 2, 3):
        sel = [r for r in rows if r["length"] == k]
        if not sel:
            continue
        feas = sum(r["feasible"] for r in sel)
        rate = 100.0 * feas / len(sel)
        paper = 100.0 * PAPER[k][0] / PAPER[k][1]
        ts = sorted(t["solve_ms"] for t in times if t["length"] == k)
        p90 = ts[int(round(0.9 * (len(ts) - 1)))] if ts else float("nan")
        fails = sum(r["status"] == "numerical_failure" for r in sel)
        print(f"{k:>2} {feas:>5}/{len(sel):<5}{rate:>6.1f}% {paper:>6.1f}% {rate - paper:>+8.1f} {statistics.median(ts) if ts else float('nan'):>10.2f} {p90:>8.2f} {fails:>9}")


if __name__ == "__main__":
    main(sys.argv[1])
