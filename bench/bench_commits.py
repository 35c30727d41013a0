"""The IQL/DmC update's speed in two source trees, alternating, so a refactor is timed against the
commit before it in the same run (BENCHMARKS.md, "The typed learner state").

    git worktree add --detach /tmp/wt_old REV
    taskset -c 1 .venv/bin/python bench/bench_commits.py /tmp/wt_old . [--rounds 2] [--steps 2000]

Each measurement runs in a fresh process that imports the tree's own ``dmc`` and its own
``bench/bench_iql.bench_jax`` (one core, XLA single-threaded), so the two trees never share a module.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ONE = """
import json, sys
sys.path[:0] = [{src!r}, {bench!r}]
from bench_iql import bench_jax
print(json.dumps({{"iql": bench_jax({steps}, False), "dmc": bench_jax({steps}, True)}}))
"""


def measure(tree: Path, steps: int) -> dict:
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    code = ONE.format(src=str(tree / "src"), bench=str(tree / "bench"), steps=steps)
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    for tree in (args.before, args.after):
        if not (tree / "src" / "dmc").is_dir() or not (tree / "bench" / "bench_iql.py").is_file():
            ap.error(f"{tree}: expected a dmc source tree (src/dmc and bench/bench_iql.py)")
    runs = {"before": [], "after": []}
    for _ in range(args.rounds):
        for name, tree in (("before", args.before), ("after", args.after)):
            runs[name].append(measure(tree.resolve(), args.steps))
    mean = {n: {u: sum(r[u] for r in rs) / len(rs) for u in ("iql", "dmc")} for n, rs in runs.items()}
    print(json.dumps({"steps": args.steps, "rounds": runs,
                      "ratio_after_over_before": {u: round(mean["after"][u] / mean["before"][u], 3) for u in ("iql", "dmc")}},
                     indent=2))


if __name__ == "__main__":
    main()
