"""The persistent compilation cache (dmc.compile_cache): where it lives, its switch, and that a program
loaded from it computes bit for bit what a fresh compilation computes."""

import json
import os
import subprocess
import sys
from pathlib import Path

from dmc import compile_cache

# 30 IQL updates (the dmc treatment) on fixed random data; prints a hash of the
# parameters and how many programs the cache supplied
SCRIPT = r"""
import hashlib, json
import jax, numpy as np
from jax import monitoring
from dmc import compile_cache
compile_cache.enable()
hits = []
monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
from dmc.agents import IQLConfig, Treatment, init_iql, make_update
from dmc.train.loop import TrainConfig, make_chunk
rng = np.random.default_rng(0)
def arrays(m, w):
    d = {"obs": rng.normal(size=(m, 11)), "act": rng.uniform(-1, 1, (m, 3)), "rew": rng.normal(size=m),
         "nxt": rng.normal(size=(m, 11)), "done": np.zeros(m)}
    if w:
        d["w"] = rng.uniform(size=m)
    return {k: jax.numpy.asarray(v, dtype=np.float32) for k, v in d.items()}
src, tar = arrays(500, True), arrays(200, False)
cfg = IQLConfig(hidden=(32, 32))
state = init_iql(jax.random.PRNGKey(1), 11, 3, cfg)
run = make_chunk(make_update(cfg), Treatment("dmc"), TrainConfig(), 30)
state, _ = run(state, src, tar)
leaves = [np.asarray(x) for x in jax.tree.leaves(state)]
print(json.dumps({"hash": hashlib.sha256(b"".join(x.tobytes() for x in leaves)).hexdigest(), "hits": len(hits)}))
"""


def _run(env_changes: dict, tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_") and k != "DMC_COMPILE_CACHE"}
    env.update(env_changes, DMC_HOME=str(tmp_path / "home"))
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_program_from_the_cache_computes_what_a_fresh_compilation_does(tmp_path):
    # the first run compiles (and writes the cache), the second loads every program from it
    cache = tmp_path / "cache"
    cold = _run({"DMC_COMPILE_CACHE": str(cache)}, tmp_path)
    assert any(cache.iterdir()), "the first run with the cache wrote no entry"
    warm = _run({"DMC_COMPILE_CACHE": str(cache)}, tmp_path)
    assert cold["hits"] == 0
    assert warm["hits"] > 0, "the second run compiled everything again"
    assert cold["hash"] == warm["hash"]


def test_the_default_folder_is_under_dmc_home_and_the_switch_turns_it_off(tmp_path, monkeypatch):
    for key in ("JAX_COMPILATION_CACHE_DIR", "DMC_COMPILE_CACHE"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("DMC_HOME", str(tmp_path))
    assert compile_cache.cache_dir() == tmp_path / "jax-cache"
    monkeypatch.setenv("DMC_COMPILE_CACHE", str(tmp_path / "elsewhere"))
    assert compile_cache.cache_dir() == tmp_path / "elsewhere"
    for off in ("0", "off", "OFF", "no"):
        monkeypatch.setenv("DMC_COMPILE_CACHE", off)
        assert compile_cache.cache_dir() is None
    monkeypatch.setenv("DMC_COMPILE_CACHE", "")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "users"))  # the user's own setting wins
    assert compile_cache.cache_dir() == tmp_path / "users"


def test_a_bad_dmc_home_means_no_cache_not_an_error(tmp_path, monkeypatch):
    for key in ("JAX_COMPILATION_CACHE_DIR", "DMC_COMPILE_CACHE"):
        monkeypatch.delenv(key, raising=False)
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("DMC_HOME", str(tmp_path / "file"))
    assert compile_cache.enable() is None
