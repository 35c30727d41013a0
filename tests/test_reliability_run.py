"""Run folders, cached stages and checkpoints never give a silently wrong result (the first hardening pass, cases
1, 2, 4, 8, 11 and 12): each test here fails on the code before the change."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dmc.cli import main
from dmc.data import load, write_hdf5
from dmc.errors import DmcError
from dmc.experiments import get_run_profile, run
from dmc.experiments.cache import cached_stage
from dmc.paths import folder_lock

TINY = dict(iql_steps=200, eval_every=100, eval_episodes=1, hidden=(32, 32), cvae_steps=30, cvae_hidden=32)


def _flip_byte(path, at: float = 0.5) -> None:
    """Corrupt a file in place, keeping its size."""
    raw = bytearray(path.read_bytes())
    i = int(len(raw) * at)
    raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))


@pytest.fixture(scope="module")
def profile():
    return get_run_profile("demo", **TINY)


@pytest.fixture(scope="module")
def other_target(random_policy_files, tmp_path_factory):
    """The random-policy target with its last 50 rows dropped: another file, same robot."""
    tar = load(random_policy_files / "target.hdf5")
    out = tmp_path_factory.mktemp("other") / "target.hdf5"
    write_hdf5(tar.select(np.arange(len(tar) - 50)), out)
    return out


def _run(files, profile, runs, target=None, **kw):
    return run("hopper-gravity-m-m", kw.pop("algo", "iql"), profile, kw.pop("seed", 0),
               source=files / "source.hdf5", target=target or files / "target.hdf5", runs_dir=runs, quiet=True, **kw)


# --- case 1: a run folder is never reused for another run -------------------------------------------------------

def test_a_finished_run_folder_refuses_another_target_and_keeps_its_result(random_policy_files, profile,
                                                                             other_target, tmp_path):
    rec = _run(random_policy_files, profile, tmp_path)
    folder = tmp_path / f"hopper-gravity-m-m-iql-{profile.name}-s0"
    before = (folder / "result.json").read_bytes()
    assert json.loads((folder / "run.json").read_text())["inputs"]["target"] == rec["inputs"]["target"]
    import jax  # every record is stamped with what made it

    assert rec["stamp"]["versions"]["jax"] == jax.__version__ and rec["stamp"]["cpu"]
    assert set(rec["stamp"]) >= {"git_commit", "git_dirty", "devices", "threads", "affinity"}
    with pytest.raises(DmcError, match=r"holds another run .*inputs\.target"):
        _run(random_policy_files, profile, tmp_path, target=other_target)
    assert (folder / "result.json").read_bytes() == before
    # the same run again resumes from the finished checkpoint: the same result, nothing relabelled
    again = _run(random_policy_files, profile, tmp_path)
    assert again["normalized_score"] == rec["normalized_score"]


def test_name_pointing_at_another_runs_folder_is_refused(random_policy_files, profile, tmp_path):
    _run(random_policy_files, profile, tmp_path, name="mine")
    before = (tmp_path / "mine" / "result.json").read_bytes()
    with pytest.raises(DmcError, match=r"holds another run .*algo: \"iql\" -> \"iql-target\""):
        _run(random_policy_files, profile, tmp_path, name="mine", algo="iql-target")
    with pytest.raises(DmcError, match=r"holds another run .*seed: 0 -> 1"):
        _run(random_policy_files, profile, tmp_path, name="mine", seed=1)
    assert (tmp_path / "mine" / "result.json").read_bytes() == before


def test_a_folder_of_an_older_dmc_is_compared_by_its_record(random_policy_files, profile, tmp_path):
    _run(random_policy_files, profile, tmp_path, name="old")
    (tmp_path / "old" / "run.json").unlink()  # as an older dmc left it: result.json, no run.json
    with pytest.raises(DmcError, match=r"another run's result .*seed: 0 -> 3"):
        _run(random_policy_files, profile, tmp_path, name="old", seed=3)
    (tmp_path / "old" / "result.json").unlink()  # a checkpoint alone cannot be checked
    with pytest.raises(DmcError, match="without run.json"):
        _run(random_policy_files, profile, tmp_path, name="old")


# --- case 2: stages, made datasets and checkpoints are verified ----------------------------------------------

def test_a_cached_stage_changed_truncated_or_deleted_is_recomputed(tmp_path, capsys):
    calls = []

    def compute(folder):
        calls.append(1)
        np.save(folder / "scores.npy", np.arange(100, dtype=np.float32))
        return {"n": 100}

    args = ("scores", {"k": 5}, {"source": "a", "target": "b"}, compute, tmp_path)
    folder, _, hit = cached_stage(*args)
    assert not hit and len(calls) == 1
    assert cached_stage(*args)[2] and len(calls) == 1
    for damage in (lambda f: _flip_byte(f, 0.9), lambda f: f.write_bytes(f.read_bytes()[:50]), os.unlink):
        damage(folder / "scores.npy")
        _, _, hit = cached_stage(*args)
        assert not hit, "a damaged stage file was trusted"
        assert "recomputing" in capsys.readouterr().err
        np.testing.assert_array_equal(np.load(folder / "scores.npy"), np.arange(100, dtype=np.float32))
    assert len(calls) == 4
    # a marker of an older dmc (no hashes) is adopted, and from then on checked
    marker = json.loads((folder / "stage.json").read_text())
    del marker["files"]
    (folder / "stage.json").write_text(json.dumps(marker))
    assert cached_stage(*args)[2]
    _flip_byte(folder / "scores.npy", 0.9)
    assert not cached_stage(*args)[2] and len(calls) == 5


def test_a_stage_being_computed_makes_the_second_process_wait_and_reuse_it(tmp_path):
    calls = []

    def compute(folder):
        calls.append(1)
        time.sleep(0.5)
        (folder / "out.txt").write_text("x")
        return {}

    args = ("slow", {}, {}, compute, tmp_path)
    hits = []
    threads = [threading.Thread(target=lambda: hits.append(cached_stage(*args)[2])) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(calls) == 1 and sorted(hits) == [False, True]


def test_corrupted_cached_scores_and_prior_are_recomputed_in_a_run(random_policy_files, profile, tmp_path, capsys):
    first = _run(random_policy_files, profile, tmp_path, algo="dmc-k", name="a")
    capsys.readouterr()
    from dmc.paths import dmc_home  # the stages live in the test run's DMC_HOME

    damaged = []
    for stage, fname in (("scores", "scores.npy"), ("prior", "cvae.msgpack")):
        for folder in (dmc_home() / "stages" / stage).iterdir():
            if (folder / fname).exists():
                _flip_byte(folder / fname, 0.7)
                damaged.append(stage)
    assert {"scores", "prior"} <= set(damaged), damaged
    second = _run(random_policy_files, profile, tmp_path, algo="dmc-k", name="b")
    err = capsys.readouterr().err
    assert "scores stage" in err and "prior stage" in err and "recomputing" in err
    assert second["normalized_score"] == first["normalized_score"]


def test_a_damaged_checkpoint_is_said_and_training_starts_over(random_policy_files, profile, tmp_path, capsys):
    first = _run(random_policy_files, profile, tmp_path, name="c")
    ckpt = tmp_path / "c" / "checkpoint.msgpack"
    for damage in (lambda f: _flip_byte(f, 0.5), lambda f: f.write_bytes(f.read_bytes()[:100])):
        damage(ckpt)
        capsys.readouterr()
        again = _run(random_policy_files, profile, tmp_path, name="c")
        assert "starting the training over" in capsys.readouterr().err
        assert again["normalized_score"] == first["normalized_score"]


def test_a_made_dataset_changed_in_place_is_made_again(tmp_path, monkeypatch, capsys):
    from dmc.experiments.pipeline import dataset_path

    monkeypatch.setenv("DMC_HOME", str(tmp_path))
    p = get_run_profile("demo", source_size=300)
    path, digest = dataset_path("hopper-source", "medium", p, 0, "source")
    original = path.read_bytes()
    _flip_byte(path, 0.6)
    assert dataset_path("hopper-source", "medium", p, 0, "source") == (path, digest)
    assert "changed since it was made" in capsys.readouterr().err
    assert path.read_bytes() == original


# --- case 4: budgets <= 0 are refused at parse time, naming the key -------------------------------------------

@pytest.mark.parametrize("item, key", [("iql_steps=0", "iql_steps"), ("eval_every=0", "eval_every"),
                                       ("eval_episodes=0", "eval_episodes"), ("hidden=0", "hidden"),
                                       ("cvae_steps=-5", "cvae_steps"), ("diffusion.width=0", "width"),
                                       ("diffusion.num_samples=-4", "num_samples"),
                                       ("iql_steps=1000", "multiple of eval_every")])
def test_budgets_of_zero_or_less_are_refused_naming_the_key(random_policy_files, tmp_path, capsys, item, key):
    rc = main(["run", "--task", "hopper-gravity-m-m", "--algo", "iql", "--profile", "demo",
               "--source", str(random_policy_files / "source.hdf5"), "--target", str(random_policy_files / "target.hdf5"),
               "--runs", str(tmp_path), "--set", item, "--quiet"])
    assert rc == 2 and key in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "a refused run left a folder"


# --- cases 8, 11, 12: paths, leftovers, locks ----------------------------------------------------------------

@pytest.mark.parametrize("name", ["../escape", "/tmp/abs", "a/b", ".hidden", ".."])
def test_run_names_that_would_escape_their_folder_are_refused(random_policy_files, profile, tmp_path, name):
    with pytest.raises(DmcError, match="--name"):
        _run(random_policy_files, profile, tmp_path / "runs", name=name)
    assert not (tmp_path / "escape").exists() and not (tmp_path / "runs").exists()


def test_a_failed_run_leaves_no_folder_behind(random_policy_files, profile, tmp_path, monkeypatch):
    import dmc.experiments.pipeline as pipeline

    with pytest.raises(DmcError):  # fails while loading the data: no folder is made at all
        _run(random_policy_files, profile, tmp_path, target=tmp_path / "missing.hdf5", name="x")
    assert not (tmp_path / "x").exists()

    def broken(*a, **k):
        raise RuntimeError("stage failed")

    monkeypatch.setattr(pipeline, "_prepare", broken)
    with pytest.raises(RuntimeError):  # fails after the folder was claimed: it is removed again
        _run(random_policy_files, profile, tmp_path, name="y")
    assert not (tmp_path / "y").exists()


def test_a_run_killed_while_writing_its_record_never_looks_finished_without_its_metrics(random_policy_files, profile,
                                                                                      tmp_path, monkeypatch):
    """result.json marks a finished run (a sweep skips it), so metrics.jsonl is written, whole, before it."""
    import dmc.experiments.pipeline as pipeline

    real = pipeline.write_text_atomic

    def dies_at(name):
        def write(path, text):
            if Path(path).name == name:
                raise KeyboardInterrupt(f"killed while writing {name}")
            real(path, text)
        return write

    monkeypatch.setattr(pipeline, "write_text_atomic", dies_at("metrics.jsonl"))
    with pytest.raises(KeyboardInterrupt):
        _run(random_policy_files, profile, tmp_path, name="a")
    assert not (tmp_path / "a" / "result.json").exists() and not (tmp_path / "a" / "metrics.jsonl").exists()

    monkeypatch.setattr(pipeline, "write_text_atomic", dies_at("result.json"))
    with pytest.raises(KeyboardInterrupt):
        _run(random_policy_files, profile, tmp_path, name="b")
    rows = [json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [100, 200] and not (tmp_path / "b" / "result.json").exists()

    monkeypatch.setattr(pipeline, "write_text_atomic", real)  # run again: it resumes from its checkpoint
    rec = _run(random_policy_files, profile, tmp_path, name="b")
    assert [r["step"] for r in rec["curve"]] == [100, 200] and (tmp_path / "b" / "result.json").exists()


def test_a_run_folder_in_use_is_refused_and_stale_temps_are_cleaned(random_policy_files, profile, tmp_path):
    folder = tmp_path / "busy"
    with folder_lock(folder):
        with pytest.raises(DmcError, match="in use by another dmc run"):
            _run(random_policy_files, profile, tmp_path, name="busy")
    stale = folder / ".checkpoint.msgpack.x1y2.tmp"
    stale.write_bytes(b"half a file")
    _run(random_policy_files, profile, tmp_path, name="busy")
    assert not stale.exists()


# --- case 10: the data are checked against the task before anything runs --------------------------------------

def test_a_run_refuses_swapped_files_and_a_target_too_small_to_learn_from(random_policy_files, profile, tmp_path):
    from dmc.behavior.make import make_dataset

    made, _ = make_dataset("hopper-source", "medium", size=300, seed=0, out=tmp_path / "src.hdf5")
    with pytest.raises(DmcError, match="swapped"):  # its metadata/domain says hopper-source
        _run(random_policy_files, profile, tmp_path, target=made, name="swap")
    tar = load(random_policy_files / "target.hdf5")
    write_hdf5(tar.select(np.arange(1)), tmp_path / "one.hdf5")
    with pytest.raises(DmcError, match="one.hdf5"):
        _run(random_policy_files, profile, tmp_path, target=tmp_path / "one.hdf5", name="one")
    assert not (tmp_path / "swap").exists() and not (tmp_path / "one").exists()


def test_a_run_folder_from_before_a_budget_field_existed_still_resumes(tmp_path):
    """obs_norm and learner_overrides were added later: a manifest without them is the same run as one
    with their defaults (so it resumes), and not the same run as one that sets them."""
    from dmc.experiments.runfolder import MANIFEST, _check

    new = {"task": "t", "algo": "iql", "seed": 0, "physics": "native",
           "budgets": {"iql_steps": 10, "obs_norm": False, "learner_overrides": {}}}
    old = {"task": "t", "algo": "iql", "seed": 0, "budgets": {"iql_steps": 10}}
    (tmp_path / MANIFEST).write_text(json.dumps(old))
    _check(tmp_path, new)  # no error
    with pytest.raises(DmcError, match="budgets.obs_norm: false -> true"):
        _check(tmp_path, {**new, "budgets": {**new["budgets"], "obs_norm": True}})
    # ... and it was trained in the installed MuJoCo's physics: a run in the default physics is another run
    with pytest.raises(DmcError, match='physics: "native" -> "mujoco210"'):
        _check(tmp_path, {**new, "physics": "mujoco210"})


def test_a_run_in_run_cache_commits_what_a_resume_needs(random_policy_files, profile, tmp_path):
    """run-cache/'s .gitignore, under the root one, lets in a run's manifest, checkpoint and metrics
    (and keeps out the lock and TensorBoard), so a fresh clone of the commit resumes the run."""
    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not installed")
    root = Path(__file__).resolve().parents[1]
    repo = tmp_path / "repo"
    (repo / "run-cache").mkdir(parents=True)
    shutil.copy(root / ".gitignore", repo / ".gitignore")
    shutil.copy(root / "run-cache" / ".gitignore", repo / "run-cache" / ".gitignore")
    rec = _run(random_policy_files, profile, repo / "run-cache", name="long")
    (repo / "run-cache" / "long" / "tb").mkdir(exist_ok=True)
    (repo / "run-cache" / "long" / "tb" / "events").write_text("x")

    def g(*a, cwd=repo):
        return subprocess.run([git, *a], cwd=cwd, check=True, capture_output=True, text=True).stdout

    g("init", "-q")
    # a DmC run keeps its behaviour prior beside the checkpoint (an IQL run here has none): committed too
    not_ignored = subprocess.run([git, "check-ignore", "-q", "run-cache/long/prior.msgpack"], cwd=repo).returncode
    assert not_ignored == 1, "prior.msgpack would not be committed"
    g("add", "run-cache")
    staged = set(g("diff", "--cached", "--name-only").split())
    for name in ("run.json", "checkpoint.msgpack", "metrics.jsonl", "result.json"):
        assert f"run-cache/long/{name}" in staged, f"{name} would not be committed"
    assert not any("/tb/" in p or p.endswith(".lock") for p in staged)
    g("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x")
    g("clone", "-q", str(repo), str(tmp_path / "clone"), cwd=tmp_path)
    clone = tmp_path / "clone" / "run-cache"
    (clone / "long" / "result.json").unlink()  # a run stopped after its last checkpoint: resumes, no retraining
    ckpt = (clone / "long" / "checkpoint.msgpack").stat().st_mtime_ns
    again = _run(random_policy_files, profile, clone, name="long")
    assert again["curve"] == rec["curve"]
    assert (clone / "long" / "checkpoint.msgpack").stat().st_mtime_ns == ckpt, "the clone trained again"
    assert "resumed" not in rec and again["resumed"]["at_step"] == profile.iql_steps  # the record says so
    last = json.loads((repo / "run-cache" / "long" / "metrics.jsonl").read_text().splitlines()[-1])
    assert again["resumed"]["train_seconds_total"] == last["seconds"] > 0
