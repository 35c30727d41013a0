"""DmC's learner: the Eq. 10 loss by hand, the CVAE prior, resume, and a tiny run that learns."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmc.agents import CVAEConfig, IQLConfig, Treatment, elbo, expectile_loss, init_iql, make_update, td_loss, train_cvae
from dmc.behavior import random_policy, rollout
from dmc.train import TrainConfig, train_offline


def test_dmc_omega_filters_per_batch_and_weights_by_score():
    w = jnp.array([0.9, 0.1, 0.5, 0.3, 0.7, 0.2])
    omega = Treatment("dmc", xi=0.5).omega(w)
    # per-batch median is 0.4: keep 0.9, 0.5, 0.7 with their own weights
    np.testing.assert_allclose(omega, [0.9, 0, 0.5, 0, 0.7, 0])
    np.testing.assert_allclose(Treatment("dmc", threshold=0.6).omega(w), [0.9, 0, 0, 0, 0.7, 0])
    np.testing.assert_allclose(Treatment("uniform").omega(w), np.ones(6))
    with pytest.raises(ValueError, match="unknown treatment"):
        Treatment("nope").omega(w)


def test_weighted_filtered_td_loss_equals_hand_value():
    # two source rows (omega 0.8 and 0 = filtered out), two target rows; two Q heads
    q_pred = jnp.array([[1.0, 2.0, 3.0, 4.0], [1.5, 2.5, 2.0, 5.0]])
    target = jnp.array([0.0, 0.0, 1.0, 1.0])
    omega = jnp.array([0.8, 0.0])
    head1 = (0.8 * 1.0**2 + 0.0 * 2.0**2) / 2 + (2.0**2 + 3.0**2) / 2
    head2 = (0.8 * 1.5**2 + 0.0 * 2.5**2) / 2 + (1.0**2 + 4.0**2) / 2
    assert float(td_loss(q_pred, target, omega, n_src=2)) == pytest.approx(head1 + head2)


def test_expectile_loss_is_asymmetric():
    d = jnp.array([2.0, -2.0])
    np.testing.assert_allclose(expectile_loss(d, 0.7), [0.7 * 4, 0.3 * 4], rtol=1e-6)


def _dataset(domain, size, seed, noise=0.0, scale=0.8):
    """A rollout of a fixed 'behaviour' (a smooth deterministic policy plus noise), for CVAE tests."""
    rng_w = np.random.default_rng(123)
    W = rng_w.normal(size=(11, 3)) * 0.3

    def policy(obs, rng):
        return np.clip(np.tanh(obs @ W) * scale + noise * rng.normal(size=(len(obs), 3)), -1, 1)

    return rollout(domain, policy, size=size, seed=seed)


def test_cvae_prefers_target_actions_over_random_ones():
    data = _dataset("hopper-gravity", 1500, seed=0, noise=0.05)
    model, params, losses = train_cvae(jax.random.PRNGKey(0), data.observations, data.actions,
                                       CVAEConfig(hidden=128, steps=1500), chunk=500)
    assert losses[-1] < losses[0]
    held = _dataset("hopper-gravity", 300, seed=1, noise=0.05)
    key = jax.random.PRNGKey(1)
    ll_data = elbo(model, params, jnp.asarray(held.observations), jnp.asarray(held.actions), key)
    rand = jax.random.uniform(key, held.actions.shape, minval=-1, maxval=1)
    ll_rand = elbo(model, params, jnp.asarray(held.observations), rand, key)
    assert float(ll_data.mean()) > float(ll_rand.mean()) + 0.5
    assert float((ll_data > ll_rand).mean()) > 0.85


def _tiny_setup(tmp_path, steps, name):
    src = rollout("hopper-source", random_policy(3), size=2000, seed=0)
    tar = _dataset("hopper-gravity", 500, seed=2, noise=0.1)
    cfg = IQLConfig(hidden=(32, 32), steps=steps)
    model, params, _ = train_cvae(jax.random.PRNGKey(0), tar.observations, tar.actions,
                                  CVAEConfig(hidden=32, steps=100), chunk=100)
    state = init_iql(jax.random.PRNGKey(1), 11, 3, cfg, prior=params)
    update = make_update(cfg, model)
    scores = np.random.default_rng(0).uniform(size=len(src)).astype(np.float32)
    tcfg = TrainConfig(steps=steps, eval_every=100, eval_episodes=2)
    return lambda out, n=steps: train_offline(state, update, src, scores, tar, "hopper-gravity", Treatment(),
                                              TrainConfig(**{**tcfg.__dict__, "steps": n}), tmp_path / out, quiet=True)


def test_resume_gives_identical_parameters(tmp_path):
    run = _tiny_setup(tmp_path, 300, "r")
    full = run("full")
    run("resumed", n=100)  # "killed" after the first checkpoint ...
    resumed = run("resumed")  # ... and the same command run again
    leaves_a = jax.tree.leaves(full.state)
    leaves_b = jax.tree.leaves(resumed.state)
    assert len(leaves_a) == len(leaves_b)
    for a, b in zip(leaves_a, leaves_b):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [r["normalized"] for r in full.curve] == [r["normalized"] for r in resumed.curve]
    assert len(resumed.curve) == 3


def test_a_checkpoint_of_another_layout_is_said_and_training_starts_over(tmp_path, capsys):
    """The typed state writes every field, "prior" too when there is none; a checkpoint without one
    (the older dict layout) is not resumed: it is said, and the run trains from step 0 to the same state."""
    from dmc import checkpoint
    from dmc.agents import IQLState
    from dmc.train.checkpoint import TRAIN_FORMAT

    src = rollout("hopper-source", random_policy(3), size=1500, seed=0)
    tar = _dataset("hopper-gravity", 400, seed=2, noise=0.1)
    cfg = IQLConfig(hidden=(32, 32), steps=300, cvae_lambda=0.0)
    state = init_iql(jax.random.PRNGKey(1), 11, 3, cfg)
    assert isinstance(state, IQLState) and state.prior is None
    scores = np.ones(len(src), np.float32)

    def run(out, n):
        return train_offline(state, make_update(cfg), src, scores, tar, "hopper-gravity", Treatment(),
                             TrainConfig(steps=n, eval_every=100, eval_episodes=1), tmp_path / out, quiet=True)

    full = run("full", 300)
    run("old", 100)
    ckpt = tmp_path / "old" / "checkpoint.msgpack"
    blob = checkpoint.read(ckpt, TRAIN_FORMAT, "test")
    assert set(blob["state"]) == {"key", "step", "actor", "q", "q_target", "v", "prior"}
    blob["state"].pop("prior")  # the older dict layout
    checkpoint.write(ckpt, blob, TRAIN_FORMAT)
    capsys.readouterr()
    again = run("old", 300)
    assert "starting the training over from step 0" in capsys.readouterr().err
    assert isinstance(again.state, IQLState) and again.state.prior is None and again.resumed_at == 0
    for a, b in zip(jax.tree.leaves(full.state), jax.tree.leaves(again.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _seed_setups(n_seeds: int, steps: int = 200):
    """Per-seed states (own init key and own CVAE prior) and per-seed scores on shared data."""
    src = rollout("hopper-source", random_policy(3), size=1500, seed=0)
    tar = _dataset("hopper-gravity", 400, seed=2, noise=0.1)
    cfg = IQLConfig(hidden=(32, 32), steps=steps)
    states, scores, model = [], [], None
    for seed in range(n_seeds):
        model, params, _ = train_cvae(jax.random.PRNGKey(10 + seed), tar.observations, tar.actions,
                                      CVAEConfig(hidden=32, steps=50), chunk=50)
        states.append(init_iql(jax.random.PRNGKey(seed), 11, 3, cfg, prior=params))
        scores.append(np.random.default_rng(seed).uniform(size=len(src)).astype(np.float32))
    return src, tar, states, scores, make_update(cfg, model)


def test_the_behaviour_prior_is_kept_once_beside_the_checkpoint_and_a_resume_uses_it(tmp_path):
    """The constant CVAE prior is half a DmC state: it goes to prior.msgpack once (not into every
    checkpoint), and a resume, also one whose prior stage was made again in other bytes, trains on
    bitwise as an uninterrupted run; a checkpoint with its prior inline (an older layout) is refused."""
    from dmc import checkpoint
    from dmc.errors import DmcError
    from dmc.train.checkpoint import PRIOR_FILE, TRAIN_FORMAT, load

    src, tar, states, scores, update = _seed_setups(2, steps=300)
    state, other = states[0], states[1]  # other: the same learner with another seed's prior

    def run(out, n, start=state):
        return train_offline(start, update, src, scores[0], tar, "hopper-gravity", Treatment("dmc"),
                             TrainConfig(steps=n, eval_every=100, eval_episodes=1), tmp_path / out, quiet=True)

    full = run("full", 300)
    folder = tmp_path / "full"
    blob = checkpoint.read(folder / "checkpoint.msgpack", TRAIN_FORMAT, "test")
    assert set(blob["state"]["prior"]) == {"file", "sha256"}  # a reference, not the parameters
    prior_file = checkpoint.read(folder / PRIOR_FILE, "dmc-train-prior/1", "test")
    for a, b in zip(jax.tree.leaves(prior_file), jax.tree.leaves(state.prior), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

    def same(a_state, b_state):
        for a, b in zip(jax.tree.leaves(a_state), jax.tree.leaves(b_state), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))

    # stopped at 100 steps; the prior file is written at the first checkpoint and not rewritten after
    run("cut", 100)
    written = (tmp_path / "cut" / PRIOR_FILE).stat().st_mtime_ns
    same(run("cut", 300).state, full.state)
    assert (tmp_path / "cut" / PRIOR_FILE).stat().st_mtime_ns == written
    # resumed where the prior stage came out different: the run goes on with the prior it started with
    run("moved", 100)
    same(run("moved", 300, start=other).state, full.state)
    # ... which it cannot do without its prior file: an error that names the file
    run("lost", 100)
    (tmp_path / "lost" / PRIOR_FILE).unlink()
    with pytest.raises(DmcError, match=PRIOR_FILE):
        load(tmp_path / "lost" / "checkpoint.msgpack", other, vmapped=False)
    # the older layout, the prior inline, is not a checkpoint this loop resumes
    run("old", 100)
    ckpt = tmp_path / "old" / "checkpoint.msgpack"
    blob = checkpoint.read(ckpt, TRAIN_FORMAT, "test")
    blob["state"]["prior"] = prior_file
    checkpoint.write(ckpt, blob, TRAIN_FORMAT)
    with pytest.raises(DmcError, match="unreadable checkpoint"):
        load(ckpt, other, vmapped=False)


def test_vmapped_seeds_match_separate_runs(tmp_path):
    from dmc.train import train_offline_seeds

    src, tar, states, scores, update = _seed_setups(2)
    tcfg = TrainConfig(steps=200, eval_every=100, eval_episodes=1)
    together = train_offline_seeds(states, update, [src, src], scores, [tar, tar], "hopper-gravity",
                                   Treatment("dmc"), tcfg, tmp_path / "both", quiet=True)
    assert len(together) == 2
    for i in range(2):
        alone = train_offline(states[i], update, src, scores[i], tar, "hopper-gravity", Treatment("dmc"), tcfg,
                              tmp_path / f"alone{i}", quiet=True)
        for a, b in zip(jax.tree.leaves(alone.state), jax.tree.leaves(together[i].state)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
        assert [r["step"] for r in together[i].curve] == [100, 200]
    # the seeds really are different runs (own init, prior and scores), not one run copied
    a0, a1 = (np.asarray(jax.tree.leaves(t.state.actor.params)[0]) for t in together)
    assert not np.allclose(a0, a1)


def test_vmapped_seeds_resume_bitwise(tmp_path):
    from dmc.train import train_offline_seeds

    src, tar, states, scores, update = _seed_setups(2)

    def go(name, steps):
        return train_offline_seeds(states, update, [src, src], scores, [tar, tar], "hopper-gravity",
                                   Treatment("dmc"), TrainConfig(steps=steps, eval_every=100, eval_episodes=1),
                                   tmp_path / name, quiet=True)

    full = go("full", 200)
    go("resumed", 100)  # stopped after the first shared checkpoint ...
    resumed = go("resumed", 200)  # ... and run again
    for f, r in zip(full, resumed):
        for a, b in zip(jax.tree.leaves(f.state), jax.tree.leaves(r.state)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert [x["normalized"] for x in f.curve] == [x["normalized"] for x in r.curve]


def test_seed_arrays_share_equal_data_and_stack_the_rest():
    from dmc.train.loop import seed_arrays

    src = rollout("hopper-source", random_policy(3), size=300, seed=0)
    other = rollout("hopper-source", random_policy(3), size=300, seed=1)
    arrays, axes = seed_arrays([src, src], [np.zeros(300), np.ones(300)])
    assert axes["obs"] is None and arrays["obs"].shape == (300, 11)
    assert axes["w"] == 0 and arrays["w"].shape == (2, 300)
    arrays, axes = seed_arrays([src, other])
    assert axes["obs"] == 0 and arrays["obs"].shape == (2, 300, 11)
    with pytest.raises(ValueError, match="equal-sized"):
        seed_arrays([src, rollout("hopper-source", random_policy(3), size=200, seed=1)])
