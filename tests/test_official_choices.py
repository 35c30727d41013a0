"""The learner choices where the paper is silent (docs/fidelity.md): the official code's defaults,
the toolkit's earlier readings behind switches, dmc-official, and the per-evaluation diagnostics."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmc.agents import CVAE, IQLConfig, Treatment, init_iql, make_update, td_loss
from dmc.agents.cvae import dataset_log_prob
from dmc.agents.iql import awr_mean, bc_loss, policy_sample
from dmc.errors import DmcError
from dmc.experiments import get_run_profile, run
from dmc.experiments.pipeline import treatment_for
from dmc.experiments.algos import get_algo
from dmc.experiments.profiles import parse_run_overrides
from dmc.train.loop import sample_indices


def _batch(w):
    n = len(w)
    return {"obs": jnp.arange(n, dtype=jnp.float32)[:, None], "act": jnp.zeros((n, 1)), "rew": jnp.zeros(n),
            "nxt": jnp.zeros((n, 1)), "done": jnp.zeros(n), "w": jnp.asarray(w, jnp.float32),
            "syn": jnp.asarray([0, 0, 1, 1, 0, 1], jnp.float32)}


def test_drop_filtered_keeps_only_the_top_scoring_rows():
    w = [0.9, 0.1, 0.5, 0.3, 0.7, 0.2]
    out = Treatment("dmc", xi=0.5, drop_filtered=True).apply(_batch(w))
    # the 3 highest scores (rows 0, 4, 2), omega = w on them, every other array gathered the same way
    assert sorted(np.asarray(out["obs"][:, 0]).tolist()) == [0, 2, 4]
    np.testing.assert_allclose(sorted(np.asarray(out["omega"])), [0.5, 0.7, 0.9])
    assert float(out["kept_frac"]) == 0.5 and out["syn"].shape == (3,)
    kept = Treatment("dmc", xi=0.5).apply(_batch(w))  # the earlier reading: all rows, omega 0 on the filtered
    assert kept["obs"].shape == (6, 1) and int((np.asarray(kept["omega"]) == 0).sum()) == 3
    with pytest.raises(ValueError, match="drop_filtered"):
        Treatment("igdf", drop_filtered=True)


def test_profile_drop_filtered_reaches_only_the_filtering_treatments():
    on, off = get_run_profile("demo"), get_run_profile("demo", drop_filtered=False)
    assert treatment_for(get_algo("dmc"), on).drop_filtered and treatment_for(get_algo("otdf"), on).drop_filtered
    assert not treatment_for(get_algo("dmc"), off).drop_filtered
    assert treatment_for(get_algo("iql"), on) == get_algo("iql").treatment  # nothing to drop


def test_mse_actor_loss_is_the_squared_error_of_the_mean():
    mean = jnp.array([[0.5, -0.5]])
    act = jnp.array([[0.0, 0.5]])
    np.testing.assert_allclose(bc_loss(mean, jnp.zeros(2), act, "mse"), [0.25 + 1.0])
    # the gaussian form with a wide sigma is a much weaker pull on the same error
    g = bc_loss(mean, jnp.full(2, 2.0), act, "gaussian") - bc_loss(mean, jnp.full(2, 2.0), mean, "gaussian")
    assert 0 < float(g[0]) < 0.05


def test_joint_td_norm_is_one_mean_over_the_batch():
    q = jnp.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    target = jnp.zeros(3)
    omega = jnp.array([0.5, 1.0])  # two source rows, one target row
    joint = td_loss(q, target, omega, 2, "joint")
    np.testing.assert_allclose(joint, 2 * (0.5 * 1 + 4 + 9) / 3, rtol=1e-6)
    split = td_loss(q, target, omega, 2, "split")
    np.testing.assert_allclose(split, 2 * ((0.5 * 1 + 4) / 2 + 9), rtol=1e-6)


def test_dataset_log_prob_is_the_decoders_gaussian_log_likelihood():
    model = CVAE(2, 16)
    key = jax.random.PRNGKey(0)
    obs, act = jnp.ones((4, 3)), jnp.full((4, 2), 0.2)
    params = model.init(key, obs, act, key)
    one = dataset_log_prob(model, params, obs, act, key, samples=1, beta=0.4)
    mean, log_std = model.apply(params, obs, act, method=CVAE.encode)
    z = mean + jnp.exp(log_std) * jax.random.normal(key, (1, *mean.shape))[0]
    dec = model.apply(params, obs, z, method=CVAE.decode)
    var = 0.1
    manual = (-0.5 * (act - dec) ** 2 / var - 0.5 * np.log(2 * np.pi * var)).sum(-1)
    np.testing.assert_allclose(one, manual, rtol=1e-5)
    # ten latents: a logsumexp, at least the best single latent's log-likelihood
    ten = dataset_log_prob(model, params, obs, act, key, samples=10)
    assert ten.shape == (4,) and np.all(np.asarray(ten) >= np.asarray(one) - 1.0)


def test_policy_sample_is_bounded_and_centred_on_the_mean():
    mean = jnp.full((4000, 1), 0.3)
    a = policy_sample(mean, jnp.full(1, -3.0), jax.random.PRNGKey(1))
    assert float(jnp.abs(a).max()) < 1.0 and abs(float(a.mean()) - 0.3) < 0.01
    assert float(a.std()) > 0.01  # a sample, not the mean


def test_synthetic_fraction_sets_the_share_of_synthetic_draws():
    idx = np.asarray(sample_indices(jax.random.PRNGKey(0), 1100, 20_000, n_real=1000, synthetic_fraction=0.5))
    assert abs((idx >= 1000).mean() - 0.5) < 0.02 and idx.min() >= 0 and idx.max() < 1100
    uniform = np.asarray(sample_indices(jax.random.PRNGKey(0), 1100, 20_000, n_real=1000))
    assert abs((uniform >= 1000).mean() - 100 / 1100) < 0.01


def test_learner_switches_are_validated_and_reachable_by_set():
    with pytest.raises(ValueError, match="actor_loss"):
        IQLConfig(actor_loss="l1")
    with pytest.raises(DmcError, match="prior_form"):
        get_run_profile("demo", prior_form="iwae")
    with pytest.raises(DmcError, match="synthetic_fraction"):
        get_run_profile("demo", synthetic_fraction=1.5)
    with pytest.raises(DmcError, match="prior_lambda"):
        get_run_profile("demo", prior_lambda=-0.5)
    o = parse_run_overrides(["actor_loss=mse", "actor_log_std=param", "prior_form=elbo", "drop_filtered=false",
                             "synthetic_rule=uniform", "td_norm=joint", "prior_samples=3"])
    p = get_run_profile("cpu", **o)
    assert p.name.startswith("cpu+") and p.learner_settings(0.1) == {
        "hidden": (256, 256), "steps": 60_000, "cvae_lambda": 0.1, "policy_lambda": 0.1, "actor_loss": "mse",
        "actor_log_std": "param", "prior": "elbo", "prior_samples": 3, "td_norm": "joint", "prior_states": "all"}
    assert p.synthetic_share(1_000_000) is None and not p.drop_filtered
    with pytest.raises(DmcError, match="synthetic_rule"):
        get_run_profile("demo", synthetic_rule="half")


def _random_batch(rng, n, obs_dim, act_dim, rew_scale=1.0):
    """n random transitions (obs, act in [-1, 1], rew, nxt, done = 0) for one learner update."""
    return {"obs": jnp.asarray(rng.normal(size=(n, obs_dim)), jnp.float32),
            "act": jnp.asarray(rng.uniform(-1, 1, (n, act_dim)), jnp.float32),
            "rew": jnp.asarray(rng.normal(size=n) * rew_scale, jnp.float32),
            "nxt": jnp.asarray(rng.normal(size=(n, obs_dim)), jnp.float32), "done": jnp.zeros(n)}


def test_every_switch_changes_the_update():
    """Each switch is live: flipping it changes the parameters after one update."""
    obs_dim, act_dim = 3, 2
    model = CVAE(act_dim, 16)
    k = jax.random.PRNGKey(0)
    prior = model.init(k, jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim)), k)
    rng = np.random.default_rng(0)
    src, tar = _random_batch(rng, 8, obs_dim, act_dim), _random_batch(rng, 8, obs_dim, act_dim)
    src["omega"] = jnp.asarray(rng.uniform(size=8), jnp.float32)

    def actor_after(**fields):
        cfg = IQLConfig(hidden=(16, 16), steps=10, **fields)
        state = init_iql(jax.random.PRNGKey(1), obs_dim, act_dim, cfg, prior=prior)
        new, metrics = make_update(cfg, model)(state, src, tar)
        assert {"q_src", "q_tar", "v_src", "v_tar", "actor_std", "synthetic_share_kept",
                "awr_weight_p50", "prior_log_lik"} <= set(metrics)
        return jax.tree.leaves(new.actor.params), jax.tree.leaves(new.q.params), metrics

    base_a, base_q, base_m = actor_after()
    for fields in ({"actor_loss": "mse"}, {"prior": "elbo"}, {"prior_states": "target"},
                   {"actor_source_weight": 0.0}):
        a, _, _ = actor_after(**fields)
        assert any(not np.allclose(x, y) for x, y in zip(a, base_a)), fields
    # Adam's first step is about lr * sign(g), so a change of the prior's latent count shows in its value
    _, _, m = actor_after(prior_samples=2)
    assert float(m["prior_log_lik"]) < float(base_m["prior_log_lik"])  # a logsumexp over fewer latents
    _, _, m = actor_after(td_norm="joint")
    assert not np.isclose(float(m["q_loss"]), float(base_m["q_loss"]))


def test_beta_zero_is_behaviour_cloning_and_a_negative_beta_is_refused():
    """exp(0 * A) = 1 for every row, whatever the critic says: the actor loss is the plain BC loss."""
    obs_dim, act_dim = 3, 2
    rng = np.random.default_rng(0)
    src, tar = (_random_batch(rng, 8, obs_dim, act_dim, rew_scale=10.0),
                _random_batch(rng, 8, obs_dim, act_dim, rew_scale=10.0))
    src["omega"] = jnp.ones(8, jnp.float32)
    metrics = {}
    for beta in (0.0, 3.0):
        cfg = IQLConfig(hidden=(16, 16), steps=10, beta=beta)
        state, update = init_iql(jax.random.PRNGKey(1), obs_dim, act_dim, cfg), make_update(cfg)
        for _ in range(20):  # let Q and V part so that A != 0
            state, m = update(state, src, tar)
        metrics[beta] = m
    m0, m3 = metrics[0.0], metrics[3.0]
    assert float(m0["awr_weight_p10"]) == float(m0["awr_weight_p90"]) == 1.0
    assert float(m3["awr_weight_p10"]) != float(m3["awr_weight_p90"])  # the check can fail: beta > 0 weights rows
    p = get_run_profile("cpu", **parse_run_overrides(["learner.beta=0"], base="cpu"))
    assert p.learner_knobs() == {"beta": 0.0}
    with pytest.raises(DmcError, match=r"learner.beta: expected a value >= 0 \(0 = behaviour cloning\)"):
        parse_run_overrides(["learner.beta=-1"], base="cpu")


def test_actor_source_weight_scales_the_source_rows_of_the_awr_loss():
    """1 is the plain batch mean (Eq. 11); 0 leaves the target rows' mean; between, a weighted mean."""
    x = jnp.asarray([4.0, 8.0, 1.0, 2.0, 3.0])  # 2 source rows, then 3 target rows
    assert np.isclose(float(awr_mean(x, 2, 1.0)), 18.0 / 5)
    assert np.isclose(float(awr_mean(x, 2, 0.0)), 2.0)
    assert np.isclose(float(awr_mean(x, 2, 0.5)), (0.5 * 12.0 + 6.0) / 4.0)
    with pytest.raises(ValueError, match="actor_source_weight"):
        IQLConfig(actor_source_weight=-0.5)
    with pytest.raises(DmcError, match="learner.actor_source_weight: expected a weight >= 0"):
        get_run_profile("cpu", **parse_run_overrides(["learner.actor_source_weight=-1"], base="cpu"))
    p = get_run_profile("cpu", **parse_run_overrides(["learner.actor_source_weight=0"], base="cpu"))
    assert p.name.startswith("cpu+") and p.learner_knobs() == {"actor_source_weight": 0.0}


TINY = dict(iql_steps=100, eval_every=100, eval_episodes=1, cvae_steps=50, cvae_hidden=32, hidden=(32, 32),
            diffusion_overrides={"train_steps": 50, "width": 32, "blocks": 1, "num_samples": 200, "sample_steps": 4,
                                 "steps_per_call": 50, "batch_size": 64, "sample_batch": 200})


def test_dmc_official_and_dmc_share_one_diffusion_model_and_log_diagnostics(random_policy_files, tmp_path,
                                                                           monkeypatch):
    """dmc trains the diffusion model once; dmc-no-guidance and dmc-official sample it unconditionally
    without training again; dmc-official labels its samples on its own (raw k-NN) score scale, keeps
    the CVAE untrained, and every record logs the diagnostics and the source-simulator return."""
    import importlib

    gen = importlib.import_module("dmc.diffusion.generate")  # the module (the package exports a function of that name)
    monkeypatch.setenv("DMC_HOME", str(tmp_path / "home"))
    p = get_run_profile("demo", **TINY)
    files = random_policy_files
    kw = dict(seed=0, source=files / "source.hdf5", target=files / "target.hdf5", runs_dir=tmp_path, quiet=True)
    rec = run("hopper-gravity-m-m", "dmc", p, **kw)
    calls = []
    real_train = gen.train

    def counting_train(*a, **k):
        state, module, losses = real_train(*a, **k)
        calls.append(len(losses))
        return state, module, losses

    monkeypatch.setattr(gen, "train", counting_train)
    ng = run("hopper-gravity-m-m", "dmc-no-guidance", p, **kw)
    off = run("hopper-gravity-m-m", "dmc-official", p, **kw)
    assert calls == [0], calls  # the second sampling resumed the finished model (no step); the third hit the cache
    assert off["algo_fields"] == {"estimator": "knn-raw", "diffusion": True, "guidance": 0.0,
                                  "diffusion_estimator": "knn", "prior_trained": False}
    assert off["inputs"]["scores"] != ng["inputs"]["scores"]  # its own raw squared-L2 k-NN scores
    h_off, h_ng = off["score_histograms"], ng["score_histograms"]
    assert h_off["edges"] != h_ng["edges"]  # labels on the raw score scale
    assert rec["treatment"]["drop_filtered"] and rec["budgets"]["actor_loss"] == "gaussian"
    # dmc-official is the published learner: its MSE actor, the joint TD mean and 10 prior latents
    assert off["budgets"]["actor_loss"] == "mse" and off["budgets"]["td_norm"] == "joint"
    assert off["learner_config"]["prior_samples"] == 10 and off["profile"] == p.name
    row = json.loads((tmp_path / f"hopper-gravity-m-m-dmc-official-{p.name}-s0" / "metrics.jsonl").read_text()
                     .splitlines()[-1])
    assert {"source_normalized", "source_return_mean", "q_src", "q_tar", "v_src", "v_tar", "actor_std",
            "omega_mean", "omega_kept", "synthetic_share_kept", "prior_log_lik", "awr_weight_p10",
            "awr_weight_p90", "target_action_mse", "source_action_mse"} <= set(row)
    assert 0 < row["target_action_mse"] < 12  # 3 action dims in [-1, 1]
    assert row["omega_kept"] == 0.5 and row["synthetic_share_kept"] > 0.5  # kept rows are mostly synthetic
    assert "source_normalized" in off["curve"][0]
    # prior_lambda reaches the algorithms with a prior, and only those
    strong = get_run_profile("demo", **TINY, prior_lambda=2.0)
    assert run("hopper-gravity-m-m", "dmc-k", strong, **kw)["cvae_lambda"] == 2.0
    assert run("hopper-gravity-m-m", "iql", strong, **kw)["cvae_lambda"] == 0.0
