"""``dmc gap``: JSON keys, score files readable without pickle, figures, the oracle, and clear errors."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from dmc.behavior import random_policy, rollout
from dmc.cli import main
from dmc.data import write_npz
from dmc.errors import DmcError
from helpers import tiny


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("gap")
    write_npz(rollout("hopper-source", random_policy(3), size=400, seed=0), d / "source.npz")
    write_npz(rollout("hopper-gravity", random_policy(3), size=200, seed=1), d / "target.npz")
    write_npz(tiny(50, obs_dim=17, action_dim=6), d / "walker.npz")
    write_npz(tiny(3), d / "three.npz")
    arrays = tiny(20).arrays()
    arrays["next_observations"][4, 2] = np.nan
    np.savez(d / "nan.npz", **arrays)
    return d


def run_json(capsys, argv):
    rc = main(argv + ["--json", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    return json.loads(out)


def test_json_report_and_npz_scores(files, tmp_path, capsys):
    out = tmp_path / "scores.npz"
    rep = run_json(capsys, ["gap", "--source", str(files / "source.npz"), "--target", str(files / "target.npz"),
                            "--out", str(out)])
    assert {"inputs", "config", "summary", "out", "figures", "seconds"} <= set(rep)
    assert rep["inputs"]["source"]["n"] == 400 and len(rep["inputs"]["target"]["sha256"]) == 64
    assert rep["config"]["k"] == 5 and rep["config"]["estimator"] == "knn" and rep["config"]["standardize"]
    assert {"rho", "w", "kl_estimate"} <= set(rep["summary"])
    with np.load(out, allow_pickle=False) as z:
        assert z["scores"].shape == z["rho"].shape == (400,)
        w = 1 / (1 + z["rho"] - z["rho"].min())
        assert np.allclose(z["scores"], w)
        meta = json.loads(str(z["config"]))
    assert meta["inputs"]["source"]["sha256"] == rep["inputs"]["source"]["sha256"]
    assert meta["config"]["k"] == 5
    for png in rep["figures"].values():
        assert open(png, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_oracle_conditional_raw_and_hdf5(files, tmp_path, capsys):
    out = tmp_path / "scores.hdf5"
    rep = run_json(capsys, ["gap", "--source", str(files / "source.npz"), "--target", str(files / "target.npz"),
                            "--estimator", "knn-conditional", "--raw", "--k", "3", "--out", str(out),
                            "--oracle-domain", "hopper-gravity", "--no-figures"])
    assert set(rep["oracle"]) >= {"mean_gap", "spearman", "auroc"}
    assert rep["oracle"]["mean_gap"] > 0 and -1 <= rep["oracle"]["spearman"] <= 1
    assert rep["config"]["estimator"] == "knn-conditional" and rep["config"]["standardize"] is False
    assert "figures" not in rep
    with h5py.File(out, "r") as f:
        assert f["scores"].shape == (400,) and f["oracle_gap"].shape == (400,)
        assert json.loads(f.attrs["config"])["config"]["k"] == 3
        scores, gap = f["scores"][()], f["oracle_gap"][()]
    from dmc.gap import load_scores

    result, extra, meta = load_scores(out)  # the reader of what `dmc gap --out` writes, in both formats
    assert np.array_equal(result.scores, scores) and np.array_equal(extra["oracle_gap"], gap)
    assert result.config["k"] == 3 and meta["inputs"]["source"]["sha256"] == rep["inputs"]["source"]["sha256"]
    npz = tmp_path / "scores.npz"
    run_json(capsys, ["gap", "--source", str(files / "source.npz"), "--target", str(files / "target.npz"),
                      "--estimator", "knn-conditional", "--raw", "--k", "3", "--out", str(npz), "--no-figures"])
    again, _, _ = load_scores(npz)
    assert np.array_equal(again.scores, result.scores) and np.array_equal(again.rho_sa, result.rho_sa)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DmcError, match="junk.npz: not a readable score file"):
        load_scores(tmp_path / "junk.npz")


def test_synthetic_source_without_qpos_and_default_cache(files, capsys):
    rep = run_json(capsys, ["gap", "--source", str(files / "target.npz"), "--target", str(files / "source.npz"),
                            "--oracle-domain", "hopper-source", "--oracle-sample", "50", "--no-figures"])
    assert rep["oracle"]["n"] == 50 and rep["out"].endswith(".npz")
    with np.load(rep["out"], allow_pickle=False) as z:
        assert z["rho"].shape == (200,)


def test_text_output(files, tmp_path, capsys):
    rc = main(["gap", "--source", str(files / "source.npz"), "--target", str(files / "target.npz"),
               "--out", str(tmp_path / "s.npz"), "--quiet"])
    text = capsys.readouterr().out
    assert rc == 0 and "rho" in text and "wrote" in text and "s_nn_hist.png" in text


@pytest.mark.parametrize(
    "source, target, extra, match",
    [
        ("source.npz", "walker.npz", [], "dims differ"),
        ("source.npz", "three.npz", [], "fewer than k=5"),
        ("nan.npz", "target.npz", [], "non-finite"),
        ("source.npz", "target.npz", ["--out", "scores.csv"], "expected a .npz or .hdf5"),
        ("source.npz", "missing.npz", [], "no such file"),
    ],
)
def test_bad_input_is_exit_2_with_one_line(files, capsys, source, target, extra, match):
    rc = main(["gap", "--source", str(files / source), "--target", str(files / target), "--quiet"] + extra)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("dmc gap: error:")
    assert match in err
