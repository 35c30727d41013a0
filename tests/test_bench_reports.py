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
