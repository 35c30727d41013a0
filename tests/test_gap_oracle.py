"""The simulator oracle: ~0 gap in the domain the data came from, > 0 under a shift; its metrics."""

from __future__ import annotations

import numpy as np
import pytest

from dmc.behavior import random_policy, rollout
from dmc.errors import DmcError
from dmc.gap import auroc, oracle_gap, oracle_metrics


@pytest.fixture(scope="module")
def hopper_source():
    return rollout("hopper-source", random_policy(3), size=300, seed=0)


def test_gap_is_zero_in_own_domain_and_positive_under_shift(hopper_source):
    own = oracle_gap(hopper_source, "hopper-source")
    shifted = oracle_gap(hopper_source, "hopper-gravity")
    assert own.shape == shifted.shape == (300,)
    # exact up to the contact solver's warm start (the replay starts cold): one contact row reaches 1e-3
    assert np.median(np.abs(own)) < 1e-5 and np.abs(own).max() < 5e-3
    assert shifted.mean() > 0.01 and (shifted > own).mean() > 0.95
    assert oracle_gap(hopper_source, "hopper-kinematic").mean() > shifted.mean() / 10


def test_gap_from_observations_when_there_is_no_qpos(hopper_source):
    bare = hopper_source.replace(qpos=None, qvel=None)
    assert np.abs(oracle_gap(bare, "hopper-source")).max() < 5e-3
    assert np.allclose(oracle_gap(bare, "hopper-gravity"), oracle_gap(hopper_source, "hopper-gravity"), atol=1e-4)


def test_sample_leaves_other_rows_nan(hopper_source):
    gap = oracle_gap(hopper_source, "hopper-gravity", sample=50, seed=1)
    assert np.isfinite(gap).sum() == 50 and np.isnan(gap).sum() == 250
    m = oracle_metrics(-np.arange(300.0), gap)
    assert m["n"] == 50
    with pytest.raises(DmcError, match="positive"):
        oracle_gap(hopper_source, "hopper-gravity", sample=0)


def test_wrong_domain_width_is_an_error(hopper_source):
    with pytest.raises(DmcError, match="observation width"):
        oracle_gap(hopper_source, "walker2d-gravity")


def test_metrics_direction_and_auroc():
    rng = np.random.default_rng(0)
    gap = rng.exponential(size=1000)
    perfect = oracle_metrics(gap * 2 + 1, gap)
    assert perfect["spearman"] == pytest.approx(1.0) and perfect["auroc"] == pytest.approx(1.0)
    w_like = 1 / (1 + gap)  # high w = close to target = low gap: pass -w, not w
    assert oracle_metrics(-w_like, gap)["auroc"] == pytest.approx(1.0)
    assert oracle_metrics(w_like, gap)["auroc"] == pytest.approx(0.0)
    noise = oracle_metrics(rng.normal(size=1000), gap)
    assert abs(noise["spearman"]) < 0.1 and abs(noise["auroc"] - 0.5) < 0.1
    assert perfect["mean_gap"] == pytest.approx(gap.mean())
    assert auroc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([False, False, True, True])) == pytest.approx(0.75)
    with pytest.raises(DmcError, match="lengths differ"):
        oracle_metrics(np.zeros(5), np.zeros(6))
