"""The measures of the bench reports that the results analysis quotes (bench/*.py are scripts)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import diffusion_gap_report  # noqa: E402

from dmc.data.transitions import Transitions  # noqa: E402


def _episodes(obs, act, length):
    n = len(obs)
    term = np.zeros(n, bool)
    term[length - 1::length] = True
    return Transitions(observations=obs.astype(np.float32), actions=act.astype(np.float32),
                       rewards=np.zeros(n, np.float32), next_observations=obs.astype(np.float32),
                       terminals=term, timeouts=np.zeros(n, bool))


def test_action_gap_measures_the_actions_next_to_the_target_states():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(120, 4))
    act = rng.uniform(-1, 1, size=(120, 3))
    target = _episodes(obs, act, 60)  # two episodes of 60 steps
    mean, std = np.zeros(4), np.ones(4)

    # the target's own behaviour at its own states: no gap, no distance
    same = diffusion_gap_report.action_gap(target, target, mean, std, k=1)
    assert same["action_gap"] == pytest.approx(0.0, abs=1e-6)
    assert same["state_distance"] == pytest.approx(0.0, abs=1e-3)

    # the same states with every action moved by c: the gap is ‖c‖² in every time bin
    c = np.array([0.5, -0.2, 0.1])
    shifted = _episodes(obs, act + c, 60)
    out = diffusion_gap_report.action_gap(shifted, target, mean, std, k=1)
    assert out["action_gap"] == pytest.approx(float(c @ c), rel=1e-4)
    for lo, hi in ((0, 30), (30, 50), (50, 100)):
        assert out[f"action_gap_steps_{lo}_{hi}"] == pytest.approx(float(c @ c), rel=1e-4)
    assert "action_gap_steps_100_1000" not in out  # no target row is that late in its episode

    # exclude_self skips a row's own match: the floor is the nearest *other* row's action
    floor = diffusion_gap_report.action_gap(target, target, mean, std, k=1, exclude_self=True)
    d = ((obs[:, None] - obs[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    nearest = d.argmin(1)
    assert floor["action_gap"] == pytest.approx(float(((act - act[nearest]) ** 2).sum(1).mean()), rel=1e-4)


def test_action_gap_bins_follow_the_target_rows_step_in_its_episode():
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(100, 2))
    act = np.zeros((100, 1))
    target = _episodes(obs, act, 100)
    late = np.where(np.arange(100)[:, None] >= 50, 1.0, 0.0)  # the data acts wrongly from step 50 on
    out = diffusion_gap_report.action_gap(_episodes(obs, late, 100), target, np.zeros(2), np.ones(2), k=1)
    assert out["action_gap_steps_0_30"] == pytest.approx(0.0, abs=1e-6)
    assert out["action_gap_steps_30_50"] == pytest.approx(0.0, abs=1e-6)
    assert out["action_gap_steps_50_100"] == pytest.approx(1.0, rel=1e-5)


def test_d4rl_stats_compare_reads_in_d4rl_std_units():
    import d4rl_stats_report as r

    mean, std = (np.asarray(v) for v in r.D4RL_MEDIUM["hopper"])
    rng = np.random.default_rng(0)
    obs = mean + std * rng.standard_normal((20000, 11))
    out = r.compare(obs, "hopper")
    assert out["max_abs_z"] < 0.05 and 0.97 < out["std_ratio_range"][0] <= out["std_ratio_range"][1] < 1.03
    moved = obs.copy()
    moved[:, 1] += 2 * std[1]  # the torso angle two D4RL stds up, its spread halved about that
    moved[:, 3] = mean[3] + 0.5 * (moved[:, 3] - mean[3])
    out = r.compare(moved, "hopper")
    assert out["z_mean"][1] == pytest.approx(2.0, abs=0.05)
    assert out["std_ratio"][3] == pytest.approx(0.5, abs=0.02)
    with pytest.raises(ValueError, match="17 wide"):
        r.compare(obs, "walker2d")
    with pytest.raises(ValueError, match="--env"):
        r.compare(obs, "ant")


def test_d4rl_stats_episodes_counts_ends_and_returns():
    import d4rl_stats_report as r

    data = _episodes(np.zeros((10, 2)), np.zeros((10, 1)), 5).replace(rewards=np.arange(10, dtype=np.float32))
    out = r.episodes(data)
    assert out["episodes"] == 2 and out["mean_length"] == 5
    assert out["return_mean"] == pytest.approx((10 + 35) / 2)


def test_the_learners_filter_keeps_what_scores_highest():
    import guidance_grid

    real = np.linspace(0.0, 1.0, 1000)
    high = guidance_grid.kept_share(real, np.full(100, 2.0), synth_share=0.5)
    low = guidance_grid.kept_share(real, np.full(100, -1.0), synth_share=0.5)
    assert high == {"synthetic_kept": 1.0, "kept_synthetic_share": 1.0}  # the top half is all synthetic
    assert low["synthetic_kept"] == 0.0
    mid = guidance_grid.kept_share(real, np.full(100, 0.5), synth_share=0.25)
    assert 0.0 < mid["synthetic_kept"] < 1.0 and 0.0 < mid["kept_synthetic_share"] < 0.5


def test_the_guidance_grid_measures_every_point_on_the_sources_scale(tmp_path):
    """A tiny end-to-end grid: real source rows are consistent in their own simulator (error ~0) and
    not in the target's; every point's record says its w, κ and Heun steps; the figure is drawn."""
    import json

    import guidance_grid
    import guidance_figure

    from dmc.behavior import random_policy, rollout
    from dmc.data import write_npz

    write_npz(rollout("hopper-source", random_policy(3), size=600, seed=0), tmp_path / "s.npz")
    write_npz(rollout("hopper-gravity", random_policy(3), size=300, seed=1), tmp_path / "t.npz")
    out = tmp_path / "grid.json"
    sets = [x for kv in ("width=16", "blocks=1", "train_steps=20", "steps_per_call=10", "sample_batch=64")
            for x in ("--set", kv)]
    assert guidance_grid.main(["--source", str(tmp_path / "s.npz"), "--target", str(tmp_path / "t.npz"),
                               "--domain", "hopper-gravity", "--task", "tiny", *sets, "--samples", "64",
                               "--eval", "16", "--checkpoint", str(tmp_path / "m" / "model.msgpack"),
                               "--grid", "0:90:0,1.2:80:4", "--json", str(out), "--quiet"]) == 0
    rec = json.loads(out.read_text())
    assert [(g["guidance"], g["kappa"], g["sample_steps"]) for g in rec["grid"]] == [(0.0, 90.0, 32), (1.2, 80.0, 4)]  # cpu: Heun 32
    src = rec["sets"]["source"]
    assert src["source_one_step_error"]["median"] < 1e-3 < src["oracle_gap"]["median"]
    assert all(np.isfinite(g["oracle_gap"]["median"]) and g["n"] == 64 for g in rec["grid"])
    guidance_figure.main([str(out), "--png", str(tmp_path / "g.png")])
    assert (tmp_path / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
