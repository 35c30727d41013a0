"""The guard of refactors: a fixed tiny DmC run and a fixed tiny IQL run give the numbers stored in
``tests/data/guard.json``. A change that should change no number (a refactor, a rename, a moved module)
must leave this test green; a change that does change numbers regenerates the file, on purpose and said
in its commit:

    .venv/bin/python tests/test_guard.py --write

The numbers are bitwise where the CPU (its name and vector extensions), JAX and NumPy are the ones the
file was written with (its ``machine``); elsewhere float rounding may differ, and the curves are compared to 1e-3 relative."""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path

import pytest

GUARD = Path(__file__).parent / "data" / "guard.json"
TINY = dict(iql_steps=200, eval_every=100, eval_episodes=2, hidden=(32, 32), cvae_steps=50, cvae_hidden=32,
            diffusion_overrides={"train_steps": 50, "width": 32, "blocks": 1, "num_samples": 200, "sample_steps": 4,
                                 "steps_per_call": 50, "batch_size": 64, "sample_batch": 200})
KEYS = ("step", "normalized", "return_mean", "source_normalized", "length_mean")


def machine() -> dict:
    import jax
    import numpy

    from dmc.stamp import stamp

    st = stamp()
    return {"cpu": st.get("cpu"), "machine": platform.machine(), "simd": st.get("cpu_simd"), "jax": jax.__version__,
            "numpy": numpy.__version__}


def guard_runs(folder: Path) -> dict:
    """The two runs' curves on the random-policy files made here (hopper, fixed seeds)."""
    from dmc.behavior import random_policy, rollout
    from dmc.data import write_hdf5
    from dmc.experiments import get_run_profile, run

    write_hdf5(rollout("hopper-source", random_policy(3), size=600, seed=0), folder / "source.hdf5")
    write_hdf5(rollout("hopper-gravity", random_policy(3), size=300, seed=1), folder / "target.hdf5")
    p = get_run_profile("demo", **TINY)
    out = {}
    for algo in ("dmc", "iql"):
        rec = run("hopper-gravity-m-m", algo, p, seed=0, source=folder / "source.hdf5",
                  target=folder / "target.hdf5", runs_dir=folder / "runs", quiet=True)
        out[algo] = {"normalized_score": rec["normalized_score"],
                     "curve": [{k: r.get(k) for k in KEYS} for r in rec["curve"]]}
    return out


def test_the_guard_runs_give_the_stored_numbers(tmp_path):
    if not GUARD.exists():
        pytest.fail(f"{GUARD} is missing: write it with `python tests/test_guard.py --write`")
    stored = json.loads(GUARD.read_text())
    got = guard_runs(tmp_path)
    if stored["machine"] == machine():
        assert got == stored["runs"]
        return
    for algo, want in stored["runs"].items():
        for a, b in zip(got[algo]["curve"], want["curve"], strict=True):
            for k in KEYS:
                assert a[k] == pytest.approx(b[k], rel=1e-3, abs=1e-3), (algo, a["step"], k)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_guard.py --write")
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        os.environ["DMC_HOME"] = str(Path(d) / "home")
        runs = guard_runs(Path(d))
    GUARD.parent.mkdir(exist_ok=True)
    GUARD.write_text(json.dumps({"machine": machine(), "runs": runs}, indent=1) + "\n")
    print(f"wrote {GUARD}")
