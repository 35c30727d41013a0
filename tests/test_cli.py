import json
from pathlib import Path

import h5py
import numpy as np

from dmc.cli import main


def test_data_make_random_info_and_determinism(tmp_path, capsys):
    a, b = tmp_path / "a.hdf5", tmp_path / "b.hdf5"
    for p in (a, b):
        assert main(["data", "make", "--domain", "hopper-kinematic", "--quality", "r", "--episodes", "2",
                     "--seed", "4", "--out", str(p), "--json"]) == 0
    made = json.loads(capsys.readouterr().out.split("\n}\n")[0] + "\n}")
    assert made["episodes"] == 2
    assert a.read_bytes() == b.read_bytes()  # the same seed gives the same bytes
    with h5py.File(a) as f:
        assert f["metadata/policy"][()] == b"random" and f["metadata/seed"][()] == 4
        assert f["metadata/domain"][()] == b"hopper-kinematic" and "dmc_version" in f["metadata"]
        assert f["infos/qpos"].shape[1] == 6
    assert main(["data", "info", str(a), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for key in ("n", "episodes", "obs_dim", "action_dim", "returns"):
        assert key in info
    assert set(info["returns"]) >= {"min", "max", "mean", "std"} and info["episodes"] == 2


def test_data_make_refuses_qualities_without_policies(capsys):
    assert main(["data", "make", "--domain", "ant-kinematic", "--quality", "medium", "--size", "10"]) == 2
    assert "no bundled" in capsys.readouterr().err


def test_data_check_text_output(tmp_path, capsys):
    p = tmp_path / "c.hdf5"
    assert main(["data", "make", "--domain", "ant-gravity", "--quality", "random", "--size", "200", "--out", str(p)]) == 0
    assert main(["data", "check", str(p), "--domain", "ant-gravity", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert res["n"] == 200 and res["target_error"] < 0.5 * res["source_error"]
    for key in ("target_error", "source_error", "n"):
        assert key in res


def test_demo_runs_both_algorithms_and_draws_the_curves(tmp_path, capsys):
    args = ["demo", "--out", str(tmp_path / "demo"), "--algos", "iql", "--json"]
    for kv in ("source_size=2000", "target_episodes=2", "iql_steps=200", "eval_every=100", "eval_episodes=1",
               "hidden=32,32"):
        args += ["--set", kv]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["algo"] for r in out["records"]] == ["iql"]
    assert np.isfinite(out["records"][0]["normalized_score"]["last"])
    assert out["figure"].endswith(".png") and (tmp_path / "demo" / "hopper-gravity-m-m-curves.png").stat().st_size > 1000


def test_demo_takes_the_published_target_from_target_dir(tmp_path, capsys, otdf):
    args = ["demo", "--out", str(tmp_path / "demo"), "--algos", "iql-target", "--target-dir", str(otdf)]
    for kv in ("source_size=2000", "iql_steps=200", "eval_every=100", "eval_episodes=1", "hidden=32,32"):
        args += ["--set", kv]
    assert main(args + ["--json"]) == 0
    rec = json.loads(capsys.readouterr().out)["records"][0]
    assert Path(rec["target_file"]) == otdf / "hopper_gravity_0.5_medium.hdf5"
    assert main(args) == 0  # the table names the target data it used
    out = capsys.readouterr().out
    assert "target data hopper_gravity_0.5_medium.hdf5" in out and "iql-target" in out
