"""Shared fixtures: an isolated cache, and the ../shared data (skipped with a reason where absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

def pytest_configure(config):
    """Every test process and the commands it starts share one JAX compilation cache (dmc.compile_cache),
    kept in .pytest_cache between runs: the suite compiles the same tiny updates many times over."""
    import os

    from dmc import compile_cache

    os.environ.setdefault("DMC_COMPILE_CACHE", str(Path(config.rootpath) / ".pytest_cache" / "jax-cache"))
    compile_cache.enable()


SHARED = Path(__file__).resolve().parents[1].parent / "shared"
OTDF = SHARED / "data" / "otdf"


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("DMC_HOME", str(tmp_path_factory.mktemp("dmc_home")))
    yield
    mp.undo()


@pytest.fixture
def otdf():
    """The folder of published OTDF target files in ../shared."""
    if not OTDF.is_dir():
        pytest.skip(f"needs the shared OTDF fixtures at {OTDF} (../shared is absent)")
    return OTDF


@pytest.fixture(scope="session")
def random_policy_files(tmp_path_factory):
    """source.hdf5 (600 hopper-source rows) and target.hdf5 (300 hopper-gravity rows) of the random
    policy: the smallest files every algorithm runs end to end on."""
    from dmc.behavior import random_policy, rollout
    from dmc.data import write_hdf5

    d = tmp_path_factory.mktemp("random_policy_data")
    write_hdf5(rollout("hopper-source", random_policy(3), size=600, seed=0), d / "source.hdf5")
    write_hdf5(rollout("hopper-gravity", random_policy(3), size=300, seed=1), d / "target.hdf5")
    return d
