"""Stand-in runners for the sweep tests: fast, and failing in chosen ways (imported by the workers)."""

import json
import os
from pathlib import Path


def fake_run(task, algo, profile, seed, runs_dir, name, quiet=True, wandb=False, publish=None, source=None, target=None,
             target_dir=None, log_every=None):
    folder = Path(runs_dir) / name
    folder.mkdir(parents=True, exist_ok=True)
    attempts = folder / "attempts"
    n = int(attempts.read_text()) + 1 if attempts.exists() else 1
    attempts.write_text(str(n))
    if algo == "boom":
        raise RuntimeError(f"boom in {name}")
    if algo == "flaky" and n == 1:
        raise RuntimeError("flaky first attempt")
    if algo == "sleep":  # stands for a long run: says who it is, then trains for a minute
        (folder / "pid").write_text(str(os.getpid()))
        import time

        time.sleep(60)
    if algo == "crash":
        os._exit(9)  # the interpreter dies: no traceback, no result
    score = 10.0 * seed + len(task)
    return {"task": task, "algo": algo, "seed": seed, "profile": profile.name,
            "normalized_score": {"last": score, "best": score + 1}, "curve": [{"step": 1, "normalized": score}],
            "pid": os.getpid(), "given": [source, target], "target_dir": target_dir, "log_every": log_every, "xla_flags": os.environ.get("XLA_FLAGS", ""), "budgets": json.loads("{}"),
            "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "mem_fraction": os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION")}
