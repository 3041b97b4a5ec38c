#!/usr/bin/env python3
"""The workspace's dependency rule (ARCHITECTURE.md), checked on `cargo metadata`.

Arrows point down only. For each workspace crate the rule names the crates it must never
reach, directly or through any chain of normal, build or dev dependencies. Exits 1 naming
every offending chain, 0 when the rule holds.
"""
import json
import subprocess
import sys

# I/O and recording crates, by name or by family prefix (arrow-*, polars-*, re_*, …).
IO = {"rerun", "parquet", "tampkit-pipeline", "tampkit-schemas", "tampkit-viz", "tch", "torch-sys"}
IO_PREFIXES = ("arrow", "polars", "re_", "parquet", "rerun", "torch", "mcap")
STAGES = {"tampkit-scenes", "tampkit-lgp-stage", "tampkit-mpc-stage", "tampkit-learn", "tampkit-train", "tampkit-sim", "tampkit-eval", "tampkit-eval-stage"}
BINARIES = {"tampkit", "tampkit-worker", "tampkit-catalog"}
CORES = {"tampkit-world", "tampkit-lgp", "tampkit-mpc"}
WORKSPACE_UP = STAGES | CORES | {"tampkit", "tampkit-worker", "tampkit-catalog", "tampkit-reports", "tampkit-pipeline", "tampkit-dataset"}

# crate -> crates it must not reach
RULE = {
    # Numerical cores: no I/O, no recording, no engine; usable as plain libraries.
    "tampkit-world": IO | STAGES | {"tampkit-lgp", "tampkit-mpc"},
    "tampkit-lgp": IO | STAGES | {"tampkit-mpc"},
    "tampkit-mpc": IO | STAGES,
    # The schemas know no workspace crate; the engine knows only the schemas.
    "tampkit-schemas": WORKSPACE_UP | {"tampkit-world"},
    "tampkit-pipeline": STAGES | CORES | {"tampkit", "tampkit-worker", "tampkit-catalog", "tampkit-reports", "tampkit-viz", "tampkit-dataset"},
    # The dataset knows the store and the schemas only: learning links no solver, no recorder.
    "tampkit-dataset": STAGES | CORES | BINARIES | {"tampkit-reports", "tampkit-viz", "rerun", "clarabel", "nalgebra"},
    # Reports read artifacts through the schemas, never a stage.
    "tampkit-reports": STAGES | CORES,
    # Stages never reach the binaries or the catalogue; a stage uses only stages above it.
    "tampkit-scenes": BINARIES | {"tampkit-lgp-stage", "tampkit-mpc-stage", "tampkit-lgp", "tampkit-mpc", "tampkit-learn", "tampkit-reports"},
    "tampkit-lgp-stage": BINARIES | {"tampkit-mpc-stage", "tampkit-mpc", "tampkit-learn", "tampkit-reports"},
    "tampkit-mpc-stage": BINARIES | {"tampkit-learn", "tampkit-reports"},
    # Learning trains on the dataset with φ from the world crate: no solver, no optimiser.
    "tampkit-learn": BINARIES | {"tampkit-reports", "tampkit-lgp", "tampkit-mpc", "clarabel"},
    "tampkit-viz": STAGES | {"tampkit-pipeline", "tampkit-schemas", "tampkit-lgp", "tampkit-mpc"},
    # The train stage's declaration is what the tampkit binary plans with: no libtorch.
    "tampkit-train": BINARIES | {"tch", "torch-sys", "tampkit-learn", "tampkit-lgp", "tampkit-mpc", "tampkit-reports"},
    # So is the eval stage's declaration.
    "tampkit-eval-stage": BINARIES | {"tch", "torch-sys", "tampkit-learn", "tampkit-eval", "tampkit-lgp", "tampkit-mpc", "tampkit-reports"},
    # The physics world is linked by the tampkit binary (check-sim): no libtorch, no solver;
    # the executor that runs learnt controllers in it lives in a stage above both.
    "tampkit-sim": BINARIES | {"tch", "torch-sys", "tampkit-learn", "tampkit-lgp", "tampkit-mpc", "tampkit-reports", "clarabel", "tampkit-pipeline"},
    # The executor runs learnt controllers in the physics: no solver, no report.
    "tampkit-eval": BINARIES | {"tampkit-lgp", "tampkit-mpc", "clarabel", "tampkit-reports"},
    # The catalogue is linked by the tampkit binary, which must start without libtorch.
    "tampkit-catalog": {"tampkit", "tampkit-worker", "tampkit-learn", "tch", "torch-sys"},
}


def main() -> int:
    meta = json.loads(subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--locked"],
        check=True, capture_output=True, text=True).stdout)
    names = {p["id"]: p["name"] for p in meta["packages"]}
    edges = {}
    for node in meta["resolve"]["nodes"]:
        edges[node["id"]] = [d["pkg"] for d in node["deps"]]
    members = {names[i]: i for i in meta["workspace_members"]}
    workspace_names = {n for rule in RULE.values() for n in rule if n.startswith("tampkit")}
    missing = sorted((set(RULE) | workspace_names) - set(members))
    if missing:
        print(f"check_deps: the rule names crates that are not workspace members: {', '.join(missing)}")
        return 1
    failures = []
    for crate, forbidden in sorted(RULE.items()):
        # Breadth-first over every dependency kind, remembering how each crate was reached.
        start = members[crate]
        parent = {start: None}
        queue = [start]
        while queue:
            node = queue.pop(0)
            for dep in edges.get(node, []):
                if dep not in parent:
                    parent[dep] = node
                    queue.append(dep)
        for node in parent:
            name = names[node]
            io_family = forbidden is not None and IO <= forbidden and name.startswith(IO_PREFIXES)
            if node != start and (name in forbidden or io_family):
                chain = []
                while node is not None:
                    chain.append(names[node])
                    node = parent[node]
                failures.append(f"{crate} must not depend on {chain[0]}: {' -> '.join(reversed(chain))}")
    for f in failures:
        print(f"check_deps: {f}")
    if not failures:
        print(f"check_deps: the dependency rule holds for {len(RULE)} crates")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
