"""Training losses every ``log_every`` learner steps, from the scan-fused chunk, changing no trained number."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from dmc.data import load
from dmc.errors import DmcError
from dmc.train.loop import log_length


@pytest.mark.parametrize("eval_every, log_every, want", [(5000, 1000, 1000), (3000, 1000, 1000), (2500, 1000, 1250),
                                                         (100, 1000, 100), (1000, 1, 1), (7, 3, 7)])
def test_log_length_splits_a_chunk_into_equal_segments(eval_every, log_every, want):
    got = log_length(eval_every, log_every)
    assert got == want and eval_every % got == 0


@pytest.mark.parametrize("bad", [0, -5, 2.5, True])
def test_log_every_must_be_a_positive_integer(bad):
    with pytest.raises(DmcError, match="log_every"):
        log_length(1000, bad)


def _args(files, n: int):
    from dmc.agents import make_learner
    from dmc.agents.treatments import Treatment

    src, tar = load(files / "source.hdf5"), load(files / "target.hdf5")
    learners = [make_learner("iql", jax.random.PRNGKey(s), 11, 3, hidden=(32, 32), steps=400, cvae_lambda=0.0)
                for s in range(n)]
    return ([s for s, _ in learners], learners[0][1], [src] * n, [np.ones(len(src), np.float32)] * n, [tar] * n,
            "hopper-gravity", Treatment("uniform"))


@pytest.mark.parametrize("n", [1, 2])
def test_losses_every_log_every_steps_change_no_number(random_policy_files, tmp_path, monkeypatch, n):
    """The same training with and without per-segment losses: bitwise the same states and curves; the
    segments' means average to the chunk's mean; TensorBoard has one point per segment per loss."""
    import dmc.train.loop as loop
    from dmc.experiments.tracking import Tracker
    from dmc.train import TrainConfig, train_offline_seeds
    from tensorboard_reader import scalars

    monkeypatch.setattr(loop, "evaluate_policy", lambda *a, **k: {"return_mean": 1.0, "return_std": 0.0,
                                                                  "normalized": 1.0, "normalized_std": 0.0})
    cfg = TrainConfig(steps=400, eval_every=200, eval_episodes=1, log_every=50)
    plain = train_offline_seeds(*_args(random_policy_files, n), cfg, tmp_path / "plain", quiet=True)
    trackers = [Tracker(tmp_path / f"run{i}", f"run{i}", {}) for i in range(n)]
    points: list[list] = [[] for _ in range(n)]

    def sink(i):
        def log(p):
            points[i].extend(p)
            trackers[i].log_losses(p)
        return log

    logged = train_offline_seeds(*_args(random_policy_files, n), cfg, tmp_path / "logged", quiet=True,
                                 on_evals=[t.log for t in trackers], on_losses=[sink(i) for i in range(n)])
    for t in trackers:
        t.close()
    for a, b in zip(plain, logged):
        assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a.state), jax.tree.leaves(b.state)))
        assert [{k: v for k, v in r.items() if k != "seconds"} for r in a.curve] == \
               [{k: v for k, v in r.items() if k != "seconds"} for r in b.curve]
    for i in range(n):
        assert [s for s, _ in points[i]] == list(range(50, 401, 50))
        row = logged[i].curve[0]  # the first chunk, steps 1-200: the mean of its 4 segments
        for key, value in points[i][0][1].items():
            assert np.mean([p[key] for _, p in points[i][:4]]) == pytest.approx(row[key], rel=1e-5, abs=1e-6)
        tb = scalars(tmp_path / f"run{i}" / "tb")
        losses = [k for k in tb if k.startswith("train/") and k.endswith("_loss")]
        assert losses and all([s for s, _ in tb[k]] == list(range(50, 401, 50)) for k in losses)
        assert [s for s, _ in tb["eval/normalized"]] == [200, 400]


def test_tracker_logs_the_evaluation_rows_losses_when_none_came_per_segment(tmp_path):
    from dmc.experiments.tracking import Tracker
    from tensorboard_reader import scalars

    t = Tracker(tmp_path, "run", {})
    t.log_losses([(50, {"q_loss": 2.0}), (100, {"q_loss": 1.0})])
    t.log({"step": 100, "normalized": 3.0, "q_loss": 1.5, "w_mean": 0.5})
    t.close()
    got = scalars(tmp_path / "tb")
    assert got["train/q_loss"] == [(50, 2.0), (100, 1.0)]  # not also the chunk's 1.5 at step 100
    assert got["train/w_mean"] == [(100, 0.5)] and got["eval/normalized"] == [(100, 3.0)]
