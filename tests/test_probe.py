"""The hostile-input probe of the first hardening pass, re-run on the tests' own fixtures: every case is a command a
new user or a bad file could give, and each must end in a clean error (exit 2, one line naming the
problem, no traceback) -- never a traceback, and never exit 0 with a wrong result (silent-wrong).

The summary line (cases, clean errors, tracebacks, silent-wrong) is printed with ``pytest -s``."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from dmc.cli import main
from dmc.data import load, write_hdf5

TINY_SETS = ["iql_steps=100", "eval_every=100", "eval_episodes=1", "hidden=16,16"]


@pytest.fixture(scope="module")
def probe_files(random_policy_files, tmp_path_factory):
    d = tmp_path_factory.mktemp("probe")
    tar = load(random_policy_files / "target.hdf5")
    write_hdf5(tar.select(np.arange(1)), d / "one_row.hdf5")
    with h5py.File(d / "huge.hdf5", "w") as f:  # declares 10^9 rows in a few KB
        for key, width in (("observations", 11), ("actions", 3), ("next_observations", 11)):
            f.create_dataset(key, shape=(10**9, width), dtype="f4", chunks=(1024, width), compression="gzip")
        for key in ("rewards", "terminals", "timeouts"):
            f.create_dataset(key, shape=(10**9,), dtype="f4", chunks=(1024,), compression="gzip")
    (d / "not_hdf5.hdf5").write_bytes(b"\x89HDF\r\n this is not an HDF5 file")
    (d / "report").mkdir()
    (d / "report" / "bad.json").write_text('{"task": "hopper-gravity-m-m", "algo": "iql", "seed": 0, '
                                          '"profile": "cpu", "normalized_score": {"last": null, "best": 3}}')
    (d / "sweep.yaml").write_text("tasks: [hopper-gravity-m-m]\nalgos: [iql]\nrunner: os:system\n")
    (d / "escape.yaml").write_text("tasks: ['../../x']\nalgos: [iql]\n")
    (d / "scores.npy").write_bytes(b"")
    np.save(d / "scores_ok.npy", np.ones(600, np.float32))
    (d / "a_dir.hdf5").mkdir()
    return d


def _cases(src, tar, d, runs) -> list[tuple[str, list[str]]]:
    run = ["run", "--task", "hopper-gravity-m-m", "--algo", "iql", "--profile", "demo", "--source", str(src),
           "--target", str(tar), "--runs", str(runs), "--quiet", *[x for kv in TINY_SETS for x in ("--set", kv)]]
    cases = [(f"run --set {kv}", run + ["--set", kv]) for kv in
             ("iql_steps=0", "eval_every=0", "eval_episodes=0", "hidden=0", "hidden=", "cvae_hidden=-1",
              "diffusion.width=0", "diffusion.train_steps=0", "diffusion.num_samples=-4", "nope=1", "iql_steps=abc",
              "eval_every=70", "prior_lambda=-3", "actor_loss=huber", "synthetic_fraction=2",
              "final_eval_episodes=1", "final_eval_episodes=-2")]
    cases += [(f"run --name {n}", run + ["--name", n]) for n in ("../escape", "/tmp/abs", "a/b", ".hidden")]
    cases += [
        ("run --seed -1", run + ["--seed", "-1"]),
        ("run --seeds 0,-1", [x for x in run] + ["--seeds", "0,-1"]),
        ("run --seeds a", run + ["--seeds", "a"]),
        ("run unknown task", [("hopper-moon-m-m" if x == "hopper-gravity-m-m" else x) for x in run]),
        ("run unknown algo", [("dmcx" if x == "iql" else x) for x in run]),
        ("run unknown profile", [("huge" if x == "demo" else x) for x in run]),
        ("run target missing", [(str(d / "missing.hdf5") if x == str(tar) else x) for x in run]),
        ("run target one row", [(str(d / "one_row.hdf5") if x == str(tar) else x) for x in run]),
        ("run target declares 10^9 rows", [(str(d / "huge.hdf5") if x == str(tar) else x) for x in run]),
        ("run target not HDF5", [(str(d / "not_hdf5.hdf5") if x == str(tar) else x) for x in run]),
        ("run source and target swapped robots", run[:1] + ["--task", "walker2d-gravity-m-m"] + run[3:]),
        ("data make --out x.txt", ["data", "make", "--domain", "hopper-source", "--quality", "random", "--size",
                                   "50", "--out", str(d / "x.txt")]),
        ("data make --out DIR", ["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "50",
                                 "--out", str(d / "a_dir.hdf5")]),
        ("data make --seed -1", ["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "50",
                                 "--seed", "-1", "--out", str(d / "y.hdf5")]),
        ("data make --size 0", ["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "0",
                                "--out", str(d / "y.hdf5")]),
        ("data check --sample 0", ["data", "check", str(tar), "--domain", "hopper-gravity", "--sample", "0"]),
        ("data check --sample -3", ["data", "check", str(tar), "--domain", "hopper-gravity", "--sample", "-3"]),
        ("diffuse --train-steps 0", ["diffuse", "--source", str(src), "--scores", str(d / "scores_ok.npy"),
                                     "--train-steps", "0", "--out", str(d / "s.hdf5")]),
        ("diffuse --samples -4", ["diffuse", "--source", str(src), "--scores", str(d / "scores_ok.npy"),
                                  "--samples", "-4", "--out", str(d / "s.hdf5")]),
        ("diffuse empty scores file", ["diffuse", "--source", str(src), "--scores", str(d / "scores.npy"),
                                       "--out", str(d / "s.hdf5")]),
        ("gap two robots", ["gap", "--source", str(src), "--target", str(tar), "--domain", "walker2d-gravity",
                            "--no-figures", "--quiet"]),
        ("report last null", ["report", str(d / "report" / "bad.json"), "--out", str(d / "rep")]),
        ("sweep runner key", ["sweep", str(d / "sweep.yaml"), "--out", str(d / "sw")]),
        ("sweep task escaping", ["sweep", str(d / "escape.yaml"), "--out", str(d / "sw2")]),
    ]
    return cases


def test_the_probe_finds_no_traceback_and_no_silent_wrong_result(random_policy_files, probe_files, tmp_path, capsys):
    src, tar = random_policy_files / "source.hdf5", random_policy_files / "target.hdf5"
    runs = tmp_path / "runs"
    outcome: dict[str, str] = {}
    for label, argv in _cases(src, tar, probe_files, runs):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse: exit 2 with its usage line
            rc = e.code
        except Exception as e:  # noqa: BLE001 -- what the probe is looking for
            outcome[label] = f"traceback {type(e).__name__}: {e}"
            continue
        err = capsys.readouterr().err
        if rc == 0:
            outcome[label] = "silent-wrong (exit 0)"
        elif rc == 2 and "Traceback" not in err and err.strip():
            outcome[label] = "clean"
        else:
            outcome[label] = f"unclean exit {rc}: {err[-200:]!r}"
    counts = {k: sum(v.startswith(k) for v in outcome.values()) for k in ("clean", "traceback", "silent-wrong")}
    with capsys.disabled():
        print(f"\nprobe: {len(outcome)} cases, {counts['clean']} clean errors, {counts['traceback']} tracebacks, "
              f"{counts['silent-wrong']} silent-wrong")
    bad = {k: v for k, v in outcome.items() if v != "clean"}
    assert not bad, json.dumps(bad, indent=1)
    assert not runs.exists() or not any(runs.iterdir()), "a refused run left a folder"
    # the run the bad cases vary is itself good: each error came from the one bad part
    good = _cases(src, tar, probe_files, runs)[0][1][:-2]
    assert main(good) == 0 and len(list(runs.iterdir())) == 1
