"""The README's "From Python" block runs as written, and ``dx.run``'s ``overrides=`` is ``--set``.

The block is executed verbatim from README.md; only the ``demo`` profiles (run and diffusion) are
swapped for tiny ones of the same name, so it runs in about a minute instead of ten."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from dmc.errors import DmcError

README = Path(__file__).resolve().parents[1] / "README.md"
TINY_DIFFUSION = {"train_steps": 50, "width": 32, "blocks": 1, "num_samples": 200, "sample_steps": 4,
                  "steps_per_call": 50, "batch_size": 64, "sample_batch": 200}
TINY_RUN = dict(source_size=2000, target_episodes=2, iql_steps=200, eval_every=100, eval_episodes=2, hidden=(32, 32),
                cvae_steps=50, cvae_hidden=32, diffusion_overrides=TINY_DIFFUSION)


def python_block(text: str, heading: str = "## From Python") -> str:
    """The first ```python block after ``heading``."""
    section = text.split(heading + "\n", 1)
    if len(section) != 2:
        raise AssertionError(f"{README}: no section {heading!r}")
    match = re.search(r"```python\n(.*?)```", section[1], re.S)
    if match is None:
        raise AssertionError(f"{README}: no ```python block under {heading!r}")
    return match.group(1)


@pytest.fixture
def tiny_demo(monkeypatch):
    """The run and diffusion ``demo`` profiles, shrunk, with the one diffusion budget they share."""
    from dmc.diffusion import profiles as diffusion_profiles
    from dmc.experiments import profiles as run_profiles

    monkeypatch.setitem(run_profiles.PROFILES, "demo", dataclasses.replace(run_profiles.PROFILES["demo"], **TINY_RUN))
    monkeypatch.setitem(diffusion_profiles.PROFILES, "demo",
                        dataclasses.replace(diffusion_profiles.PROFILES["demo"], **TINY_DIFFUSION))


def test_the_readme_python_block_runs_as_written(tmp_path, monkeypatch, tiny_demo):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DMC_TARGET_DIR", raising=False)  # the target is made, as on a fresh machine
    code = python_block(README.read_text())
    namespace: dict = {"__name__": "readme"}
    exec(compile(code, f"{README}:From Python", "exec"), namespace)
    results = sorted(tmp_path.glob("runs/*/result.json"))
    assert len(results) >= 1, "the block made no run"
    for value in namespace.values():  # every run record the block made names a folder that exists
        if isinstance(value, dict) and "run_dir" in value:
            assert (Path(value["run_dir"]) / "result.json").exists()


def test_the_readme_block_makes_every_file_it_reads():
    """No literal dataset file name: each file comes from an earlier line (a run's record)."""
    code = python_block(README.read_text())
    assert not re.findall(r"""["'][^"']+\.(?:hdf5|h5|npz)["']""", code)


def test_demo_profiles_mean_one_diffusion_budget():
    from dmc.diffusion.profiles import get_profile
    from dmc.experiments.profiles import PROFILES

    run_demo = PROFILES["demo"]
    assert run_demo.diffusion == "demo"
    assert get_profile("demo", **run_demo.diffusion_overrides) == get_profile("demo")


def test_overrides_are_the_set_keys_parsed_alike():
    from dmc.experiments import get_run_profile, profile_with
    from dmc.experiments.profiles import parse_run_overrides

    items = ["iql_steps=3000", "eval_every=1000", "hidden=64,64", "diffusion.num_samples=500",
             "learner.expectile=0.8", "knn_exact=true"]
    want = get_run_profile("demo", **parse_run_overrides(items, "demo"))
    as_dict = {"iql_steps": 3000, "eval_every": 1000, "hidden": (64, 64), "diffusion.num_samples": 500,
               "learner.expectile": 0.8, "knn_exact": True}
    assert profile_with("demo", as_dict) == want == profile_with("demo", items)
    assert want.name.startswith("demo+") and want.hidden == (64, 64) and want.knn_exact is True
    assert want.diffusion_overrides["num_samples"] == 500 and want.learner_overrides == {"expectile": 0.8}
    assert profile_with("demo", None) == profile_with("demo", {}) == get_run_profile("demo")


@pytest.mark.parametrize("bad, says", [({"iql_step": 10}, "did you mean iql_steps"),
                                       ({"iql_steps": "many"}, "not a valid int for iql_steps"),
                                       ("iql_steps=10", "not one string")])
def test_bad_overrides_name_the_key(bad, says):
    from dmc.experiments import profile_with

    with pytest.raises(DmcError, match=says):
        profile_with("demo", bad)


def test_run_refuses_a_bad_override_before_any_stage(tmp_path):
    import dmc.experiments as dx

    with pytest.raises(DmcError, match="unknown key 'iql_step'"):
        dx.run("hopper-gravity-m-m", "iql", "demo", overrides={"iql_step": 10}, runs_dir=tmp_path)
    assert not (tmp_path / "runs").exists() and not any(tmp_path.iterdir())
