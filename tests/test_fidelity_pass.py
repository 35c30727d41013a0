"""The second fidelity pass (docs/fidelity.md): the paper's actor, SPOT's prior training, the official
synthetic share, the published code's k-NN indexing and initialisation, stages per task, dmc-robust."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax.traverse_util import flatten_dict

from dmc.agents.cvae import CVAE, CVAEConfig, dataset_log_prob, fold_state_norm, state_stats, training_loss
from dmc.agents.iql import IQLConfig
from dmc.agents.networks import GaussianActor
from dmc.errors import DmcError
from dmc.experiments.algos import ROBUST_SWITCHES, get_algo
from dmc.experiments.profiles import PROFILES, get_run_profile, parse_run_overrides
from dmc.experiments.report import load_records
from dmc.gap.knn import knn_gap_arrays
from dmc.nn import torch_default_init


def test_the_default_actor_is_the_papers_gaussian_with_a_state_dependent_clamped_log_std():
    assert IQLConfig().actor_loss == "gaussian" and IQLConfig().actor_log_std == "state"
    actor = GaussianActor(2, (16, 16))
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(64, 5)) * 50.0, jnp.float32)
    params = actor.init(jax.random.PRNGKey(0), obs)
    assert "log_std" not in params["params"]  # no free vector: a head
    mean, log_std = actor.apply(params, obs)
    assert mean.shape == log_std.shape == (64, 2) and float(jnp.abs(mean).max()) <= 1.0
    assert float(log_std.std(0).min()) > 0  # varies with the state
    assert float(log_std.min()) >= -20.0 and float(log_std.max()) <= 2.0
    assert float(log_std.min()) < -5.0 or float(log_std.max()) == 2.0  # large inputs reach the wide clamp
    old = GaussianActor(2, (16, 16), "param")
    p_old = old.init(jax.random.PRNGKey(0), obs)
    _, ls = old.apply(p_old, obs)
    assert p_old["params"]["log_std"].shape == (2,) and float(ls.std(0).max()) == 0.0
    with pytest.raises(ValueError, match="actor_log_std"):
        IQLConfig(actor_log_std="free")


def _cvae(obs_dim=4, act_dim=2, hidden=16):
    model = CVAE(act_dim, hidden)
    o, a = jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))
    return model, model.init(jax.random.PRNGKey(3), o, a, jax.random.PRNGKey(4))


def test_folding_the_state_normaliser_gives_the_same_prior_on_raw_states():
    model, params = _cvae()
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(32, 4)) * [1.0, 10.0, 0.1, 5.0] + [0.0, 3.0, -2.0, 40.0]).astype(np.float32)
    act = rng.uniform(-1, 1, (32, 2)).astype(np.float32)
    mean, std = state_stats(obs)
    folded = fold_state_norm(params, mean, std, 4)
    key = jax.random.PRNGKey(5)
    on_norm = dataset_log_prob(model, params, jnp.asarray((obs - mean) / std), jnp.asarray(act), key, 4, 0.4)
    on_raw = dataset_log_prob(model, folded, jnp.asarray(obs), jnp.asarray(act), key, 4, 0.4)
    np.testing.assert_allclose(on_raw, on_norm, rtol=1e-4, atol=1e-4)
    assert not np.allclose(dataset_log_prob(model, params, jnp.asarray(obs), jnp.asarray(act), key, 4, 0.4), on_norm)


def test_spot_loss_is_the_mean_reconstruction_error_plus_half_the_mean_kl():
    model, params = _cvae()
    rng = np.random.default_rng(1)
    obs, act = jnp.asarray(rng.normal(size=(8, 4)), jnp.float32), jnp.asarray(rng.uniform(-1, 1, (8, 2)), jnp.float32)
    key = jax.random.PRNGKey(0)
    recon, mu, log_std = model.apply(params, obs, act, key)
    kl = -0.5 * (1 + 2 * log_std - mu**2 - jnp.exp(2 * log_std))  # SPOT's KL_loss before its mean
    want = float(((recon - act) ** 2).mean() + 0.5 * kl.mean())
    assert float(training_loss(model, params, obs, act, key, 0.5, "spot")) == pytest.approx(want, rel=1e-5)
    summed = float(((recon - act) ** 2).sum(-1).mean() + 0.5 * kl.sum(-1).mean())
    assert float(training_loss(model, params, obs, act, key, 0.5, "sum")) == pytest.approx(summed, rel=1e-5)
    assert CVAEConfig().steps == 100_000 and CVAEConfig().batch == 256 and CVAEConfig().state_norm
    assert PROFILES["paper"].cvae_steps == 100_000 and PROFILES["cpu"].cvae_loss == "spot"


def test_the_untrained_prior_is_initialised_as_pytorch_does():
    model, params = _cvae(11, 3, 256)
    torch_like = torch_default_init(params, jax.random.PRNGKey(0))
    for path, w in flatten_dict(torch_like).items():
        fan_in = flatten_dict(torch_like)[(*path[:-1], "kernel")].shape[0]
        assert float(jnp.abs(w).max()) <= 1 / np.sqrt(fan_in) + 1e-7, path
        assert float(jnp.abs(w).max()) > 0.5 / np.sqrt(fan_in), path  # biases are drawn too, not zero
    rng = np.random.default_rng(0)
    obs, z = jnp.asarray(rng.normal(size=(256, 11)), jnp.float32), jnp.asarray(rng.normal(size=(256, 6)), jnp.float32)
    flax_out = float(jnp.abs(model.apply(params, obs, z, method=CVAE.decode)).mean())
    torch_out = float(jnp.abs(model.apply(torch_like, obs, z, method=CVAE.decode)).mean())
    assert torch_out < 0.5 * flax_out  # near-zero actions, where Flax's init pulls toward a random function


def test_official_knn_indexing_takes_the_k_minus_1_th_other_source_point():
    rng = np.random.default_rng(0)
    xs, xt = rng.normal(size=(300, 3)), rng.normal(size=(80, 3)) + 0.5
    five = knn_gap_arrays(xs, xt, 5, exact=True, quiet=True)
    four = knn_gap_arrays(xs, xt, 4, exact=True, quiet=True)
    official = knn_gap_arrays(xs, xt, 5, exact=True, quiet=True, source_k=4)
    np.testing.assert_array_equal(official.nu_target, five.nu_target)
    np.testing.assert_array_equal(official.nu_source, four.nu_source)
    assert official.config["source_k"] == 4 and "source_k" not in five.config
    with pytest.raises(DmcError, match="source_k"):
        knn_gap_arrays(xs, xt, 5, exact=True, quiet=True, source_k=6)


def test_the_synthetic_share_follows_the_official_buffer_whatever_the_sample_count():
    p = get_run_profile("cpu")
    assert p.synthetic_rule == "official"
    assert p.synthetic_share(1_000_000) == 0.5 and p.synthetic_share(2_000_000) == 0.5
    assert p.synthetic_share(400_000) == pytest.approx(1e6 / 1.4e6)  # a medium-replay-sized source: ~71%
    fixed = get_run_profile("cpu", **parse_run_overrides(["synthetic_rule=fixed", "synthetic_fraction=0.3"]))
    assert fixed.synthetic_share(400_000) == 0.3
    assert get_run_profile("cpu", synthetic_rule="uniform").synthetic_share(400_000) is None


def test_dmc_robust_is_dmc_plus_the_stated_switches():
    dmc, robust, upsample = get_algo("dmc"), get_algo("dmc-robust"), get_algo("dmc-upsample-target")
    differs = {f.name for f in dataclasses.fields(dmc) if getattr(dmc, f.name) != getattr(robust, f.name)}
    # beyond what reports print (DmC's display name and paper column), the stated switches
    assert differs - {"display", "paper_column"} == {"name", "description", "guidance", "diffusion_data",
                                                    "cvae_steps_max", "profile_fixed"}
    assert (robust.guidance, robust.diffusion_data, robust.cvae_steps_max) == (0.0, "target", 10_000)
    assert robust.profile_fixed == ROBUST_SWITCHES
    # the structure is dmc-upsample-target's: the variant the protocol's criterion chose
    same = {f.name for f in dataclasses.fields(dmc) if getattr(upsample, f.name) == getattr(robust, f.name)}
    assert same >= {"estimator", "diffusion", "treatment", "cvae_lambda", "guidance", "diffusion_data", "learner"}
    p = robust.profile(get_run_profile("cpu"))
    assert p.name == "cpu" and {k: getattr(p, k) for k, _ in ROBUST_SWITCHES} == dict(ROBUST_SWITCHES)
    with pytest.raises(DmcError, match="dmc-robust fixes synthetic_rule"):  # a --set of another value
        robust.profile(get_run_profile("cpu", synthetic_rule="uniform"))


def test_records_made_under_the_earlier_defaults_are_their_own_profile(tmp_path):
    def record(name, profile, budgets):
        r = {"task": "hopper-gravity-m-m", "algo": "dmc", "seed": 0, "profile": profile, "physics": "mujoco210",
             "normalized_score": {"last": 1.0, "best": 2.0}, "budgets": budgets,
             "curve": [{"step": 100, "normalized": 1.0, "return_mean": 0.0}]}
        (tmp_path / f"{name}.json").write_text(json.dumps(r))

    record("old", "cpu", {"iql_steps": 60000})
    record("old-hashed", "cpu+f6522e", {"iql_steps": 60000})
    record("new", "cpu", {"iql_steps": 60000, "defaults": "2026-12-22"})
    record("archived", "cpu-v1", {"iql_steps": 60000})
    runs = load_records([tmp_path])[0]
    assert sorted(r["profile"] for r in runs) == ["cpu", "cpu-v1", "cpu-v2", "cpu-v2+f6522e"]


def test_print_config_shows_what_a_run_is_configured_with(capsys):
    from dmc.cli import main

    assert main(["run", "--task", "hopper-gravity-m-m", "--algo", "dmc-robust", "--profile", "cpu",
                 "--set", "iql_steps=30000", "--print-config"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["budgets"]["actor_loss"] == "mse" and cfg["budgets"]["iql_steps"] == 30000  # fixed and --set
    assert cfg["algo"]["treatment"]["drop_filtered"] and cfg["diffusion"]["width"] == 512
    assert cfg["profile"].startswith("cpu+")
