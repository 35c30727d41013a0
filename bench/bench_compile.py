"""Time spent compiling in one run, and what the persistent compilation cache (dmc.compile_cache) saves.

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        taskset -c 0 .venv/bin/python bench/bench_compile.py [--algos iql,dmc]

Each (algorithm, mode) is a fresh process with its own empty DMC_HOME, so every stage runs: "off" (no
cache), "cold" (an empty cache: compiles and writes it), "warm" (the cache the cold run wrote: a further
seed, task or resumed run on this machine). The run is the cpu profile's networks and batch sizes on a
small made dataset with short budgets: compilation depends on the shapes, not on the number of steps
a scan runs, so the compile seconds are a cpu-profile run's; the wall seconds are not. The compile
seconds are XLA's backend compilation summed over the run (jax.monitoring), the saved ones as JAX
reports them for the programs it loaded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

OVERRIDES = ["iql_steps=5000", "eval_every=5000", "eval_episodes=2", "final_eval_episodes=0", "cvae_steps=1000",
             "diffusion.train_steps=1000", "diffusion.num_samples=2000"]

CHILD = r"""
import json, sys, time
from jax import monitoring
events = {"compile": 0.0, "saved": 0.0, "hits": 0}
def on_duration(name, secs, **kw):
    if name == "/jax/core/compile/backend_compile_duration":
        events["compile"] += secs
    elif name == "/jax/compilation_cache/compile_time_saved_sec":
        events["saved"] += secs
def on_event(name, **kw):
    if name.endswith("cache_hits"):
        events["hits"] += 1
monitoring.register_event_duration_secs_listener(on_duration)
monitoring.register_event_listener(on_event)
from dmc.experiments import run
algo, source, target, runs, overrides = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], json.loads(sys.argv[5])
t0 = time.time()
run(None, algo, "cpu", source=source, target=target, runs_dir=runs, quiet=True, overrides=overrides)
print(json.dumps({**events, "wall": time.time() - t0}))
"""


def make_data(folder: Path) -> tuple[Path, Path]:
    from dmc.behavior import random_policy, rollout
    from dmc.data import write_hdf5

    src, tar = folder / "source.hdf5", folder / "target.hdf5"
    write_hdf5(rollout("hopper-source", random_policy(3), size=20_000, seed=0), src)
    write_hdf5(rollout("hopper-gravity", random_policy(3), size=2_000, seed=1), tar)
    return src, tar


def one(algo: str, mode: str, src: Path, tar: Path, work: Path, cache: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION") and k != "DMC_COMPILE_CACHE"}
    env["DMC_HOME"] = str(work / f"home-{algo}-{mode}")
    env["DMC_COMPILE_CACHE"] = "off" if mode == "off" else str(cache)
    out = subprocess.run([sys.executable, "-c", CHILD, algo, str(src), str(tar), str(work / f"runs-{mode}"),
                          json.dumps(OVERRIDES)], env=env, capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"{algo} {mode} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--algos", default="iql,dmc")
    args = ap.parse_args()
    result = {"machine": platform.processor() or platform.machine(), "overrides": OVERRIDES}
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        src, tar = make_data(work)
        for algo in args.algos.split(","):
            cache = work / f"cache-{algo}"
            result[algo] = {mode: one(algo, mode, src, tar, work, cache) for mode in ("off", "cold", "warm")}
            print(algo, json.dumps(result[algo]), file=sys.stderr, flush=True)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
