"""dmc.diffusion: EDM formulas, the sampler, guidance, the condition path, I/O, resume, and a toy proof."""

from __future__ import annotations

import math

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmc.cli import main
from dmc.data import Transitions, load, write_hdf5
from dmc.diffusion import (
    DiffusionModel, Layout, Normalizer, fit, generate, get_profile, guided, heun_sample, pack, read_scores,
    sample_normalized, train, train_and_generate, unpack,
)
from dmc.diffusion import edm
from dmc.diffusion.profiles import parse_overrides
from dmc.diffusion.train import make_module, make_optimizer, init_state
from dmc.errors import DmcError
from helpers import tiny

# a network small enough for unit tests (the profiles' sizes are for real data); the tests share
# one x width (10 = 2·3 obs + 2 actions + r + terminal) and train_steps so that XLA compiles once
TINY = dict(width=16, blocks=1, dim_t=8, fourier_dim=4, batch_size=32, steps_per_call=5, sample_steps=4,
            sample_batch=64, train_steps=20)
X_DIM = 10


# -- EDM formulas (EDM Table 1) --------------------------------------------------------------------
@pytest.mark.parametrize("sigma, sd, skip, out, inp", [
    (1.0, 1.0, 0.5, 1 / math.sqrt(2), 1 / math.sqrt(2)),
    (2.0, 1.0, 1 / 5, 2 / math.sqrt(5), 1 / math.sqrt(5)),
    (0.5, 0.5, 0.5, 0.25 / math.sqrt(0.5), 1 / math.sqrt(0.5)),
])
def test_preconditioning_matches_hand_values(sigma, sd, skip, out, inp):
    assert float(edm.c_skip(sigma, sd)) == pytest.approx(skip, rel=1e-6)
    assert float(edm.c_out(sigma, sd)) == pytest.approx(out, rel=1e-6)
    assert float(edm.c_in(sigma, sd)) == pytest.approx(inp, rel=1e-6)
    assert float(edm.c_noise(sigma)) == pytest.approx(0.25 * math.log(sigma), abs=1e-7)


def test_precondition_combines_skip_and_network():
    x, sigma = jnp.full((3, 2), 2.0), jnp.array([1.0, 2.0, 0.5])
    got = edm.precondition(lambda xi, cn: jnp.ones_like(xi) * cn[:, None], x, sigma)
    want = edm.c_skip(sigma)[:, None] * 2.0 + edm.c_out(sigma)[:, None] * 0.25 * np.log(sigma)[:, None]
    np.testing.assert_allclose(got, np.broadcast_to(want, (3, 2)), rtol=1e-6)
    seen = {}
    edm.precondition(lambda xi, cn: seen.setdefault("x", xi), x, sigma)  # the network sees c_in·x
    np.testing.assert_allclose(seen["x"], 2.0 * edm.c_in(sigma)[:, None] * np.ones((3, 2)), rtol=1e-6)


@pytest.mark.parametrize("sigma, sd, want", [(1.0, 1.0, 2.0), (2.0, 1.0, 5 / 4), (0.5, 0.5, 8.0)])
def test_loss_weight(sigma, sd, want):
    assert float(edm.loss_weight(sigma, sd)) == pytest.approx(want, rel=1e-6)
    assert float(edm.loss_weight(sigma, sd)) == pytest.approx((sigma**2 + sd**2) / (sigma * sd) ** 2)


def test_sigma_sampling_is_log_normal_and_schedule_spans_min_max():
    log_s = np.log(np.asarray(edm.sample_sigma(jax.random.PRNGKey(0), 200_000)))
    assert log_s.mean() == pytest.approx(-1.2, abs=0.02) and log_s.std() == pytest.approx(1.2, abs=0.02)
    s = np.asarray(edm.sigma_schedule(16))
    assert s[0] == pytest.approx(80.0) and s[-2] == pytest.approx(0.002, rel=1e-4) and s[-1] == 0.0
    assert np.all(np.diff(s) < 0)


@pytest.mark.parametrize("churn, steps", [(edm.Churn(), 32),
                                          (edm.Churn(S_churn=40, S_min=0.05, S_max=50, S_noise=1.003), 64)])
def test_heun_recovers_a_gaussian_with_the_ideal_denoiser(churn, steps):
    # data ~ N(mu, s²): the ideal denoiser is mu + (x - mu)·s²/(s² + σ²)
    mu, s = 1.0, 0.5  # (the N(0, σ_max²) prior shifts the mean by about -mu·s/σ_max)
    ideal = lambda x, sigma: mu + (x - mu) * s**2 / (s**2 + sigma[:, None] ** 2)
    x = np.asarray(heun_sample(ideal, jax.random.PRNGKey(1), (20_000, 2), steps, churn=churn))
    assert x.mean() == pytest.approx(mu, abs=0.02) and x.std() == pytest.approx(s, rel=0.05)


def test_guidance_mixes_denoiser_outputs_eq5():
    cond = lambda x, sigma, y, null: jnp.where(null[:, None], -1.0, y[:, None]) * jnp.ones_like(x)
    x, s, y = jnp.zeros((4, 3)), jnp.ones(4), jnp.full(4, 2.0)
    for w in (0.0, 1.0, 1.2, 3.0):
        np.testing.assert_allclose(guided(cond, y, w)(x, s), w * 2.0 + (1 - w) * -1.0, rtol=1e-6)


def test_condition_and_null_token_reach_the_network():
    p = get_profile("demo", **TINY)
    module = make_module(p, X_DIM)
    params = init_state(module, make_optimizer(p), X_DIM, 0).params
    x, cn = jnp.ones((2, X_DIM)), jnp.zeros(2)
    apply = jax.jit(module.apply)
    f = lambda y, null: np.asarray(apply(params, x, cn, jnp.asarray(y), jnp.asarray(null)))
    assert np.abs(f([0.0, 0.0], [False, False]) - f([1.0, 1.0], [False, False])).max() > 1e-4
    assert np.abs(f([1.0, 1.0], [False, False]) - f([1.0, 1.0], [True, True])).max() > 1e-4
    np.testing.assert_array_equal(f([0.0, 5.0], [True, True])[0], f([0.0, 5.0], [True, True])[1])  # ∅ ignores y


# -- data layout -------------------------------------------------------------------------------------
def test_normaliser_round_trip_and_terminal_untouched():
    data = tiny(200, obs_dim=4, action_dim=2, seed=3)
    x = pack(data)
    norm = Normalizer.fit(x, np.linspace(0, 1, 200))
    z = norm.normalize(x)
    np.testing.assert_allclose(z[:, :-1].mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(z[:, :-1].std(0), 1, atol=1e-4)
    np.testing.assert_array_equal(z[:, -1], data.terminals)
    np.testing.assert_allclose(norm.unnormalize(z), x, atol=1e-5)
    back = unpack(norm.unnormalize(z), Layout(4, 2))
    for k in ("observations", "actions", "rewards", "next_observations", "terminals"):
        np.testing.assert_allclose(getattr(back, k), getattr(data, k), atol=1e-5)
    again = Normalizer.from_dict(norm.to_dict())
    np.testing.assert_array_equal(again.normalize(x), z)
    assert norm.normalize_y([0.5])[0] == pytest.approx(0.0, abs=1e-6)


def test_output_thresholds_terminals_and_clips_actions():
    lay = Layout(obs_dim=1, action_dim=2)  # x = [s, a0, a1, r, s', terminal]
    x = np.array([[0.1, 1.5, -0.3, 1.0, 0.2, 0.49],
                  [0.1, -2.0, 0.7, 1.0, 0.2, 0.51],
                  [0.1, 0.2, 9.0, 1.0, 0.2, 1.30]], np.float32)
    t = unpack(x, lay)
    np.testing.assert_array_equal(t.terminals, [0, 1, 1])
    np.testing.assert_allclose(t.actions, [[1.0, -0.3], [-1.0, 0.7], [0.2, 1.0]], rtol=1e-6)
    t2 = unpack(x, lay, action_bounds=(np.array([-0.5, 0.0]), np.array([0.5, 0.4])))
    np.testing.assert_allclose(t2.actions, [[0.5, 0.0], [-0.5, 0.4], [0.2, 0.4]], rtol=1e-6)
    assert t.timeouts.sum() == 0 and t.rewards.tolist() == [1.0, 1.0, 1.0]


# -- scores files and errors ---------------------------------------------------------------------
def test_scores_length_mismatch_names_the_file(tmp_path, capsys):
    data = tiny(30)
    src, sc = tmp_path / "src.hdf5", tmp_path / "gap.npz"
    write_hdf5(data, src)
    np.savez(sc, scores=np.ones(29, np.float32), rho=np.zeros(29))
    with pytest.raises(DmcError, match=r"gap\.npz.*29 scores.*30"):
        read_scores(sc, n=30)
    assert main(["diffuse", "--source", str(src), "--scores", str(sc), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "gap.npz" in err and "29" in err and len(err.strip().splitlines()) == 1
    np.save(tmp_path / "s.npy", np.ones(30))
    assert read_scores(tmp_path / "s.npy", n=30).shape == (30,)
    with pytest.raises(DmcError, match="no array 'scores'"):
        np.savez(tmp_path / "bad.npz", w=np.ones(30))
        read_scores(tmp_path / "bad.npz")
    with pytest.raises(DmcError, match="must match"):
        fit(data, np.ones(10), "demo", **TINY)


def test_profiles_and_overrides():
    for name, w in (("demo", 256), ("cpu", 512), ("paper", 2048)):
        assert get_profile(name).width == w and get_profile(name).blocks == 6
    assert get_profile("paper").samples_for(10) == 1_000_000 and get_profile("paper").samples_for(2_000_000) == 2_000_000
    assert get_profile("paper").batch_size == 1024 and get_profile("paper").sample_steps == 128
    assert get_profile("paper").S_churn > 0 and get_profile("demo").guidance == 1.2
    assert get_profile("cpu", width=64).width == 64 and get_profile("cpu").width == 512
    with pytest.raises(DmcError, match="unknown diffusion profile"):
        get_profile("fast")
    with pytest.raises(DmcError, match="field"):
        get_profile("demo", widht=3)
    assert parse_overrides(["width=64", "layer_norm=true", "lr=1e-3", "num_samples=none"]) == dict(
        width=64, layer_norm=True, lr=1e-3, num_samples=None)
    for bad in (["widht=3"], ["width"], ["width=abc"]):
        with pytest.raises(DmcError, match="--set"):
            parse_overrides(bad)


# -- checkpoint / resume -----------------------------------------------------------------------------
def test_killed_training_resumes_bitwise_identical(tmp_path):
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(64, X_DIM)).astype(np.float32), rng.uniform(size=64).astype(np.float32)
    p = get_profile("demo", **TINY, checkpoint_every=5)
    full, _, l_full = train(x, y, p, seed=7, quiet=True)
    ck = tmp_path / "run.ckpt"
    half, _, _ = train(x, y, p, seed=7, checkpoint=ck, stop_at=10, quiet=True)  # "killed" after step 10
    assert int(half.step) == 10 and ck.exists()
    resumed, _, l_rest = train(x, y, p, seed=7, checkpoint=ck, quiet=True)
    assert int(resumed.step) == 20 and len(l_rest) == 10
    np.testing.assert_array_equal(l_rest, l_full[10:])
    for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(DmcError, match="different data, profile or seed"):
        train(x, y, p, seed=8, checkpoint=ck, quiet=True)
    ck.write_bytes(b"not msgpack at all")
    with pytest.raises(DmcError, match="checkpoint"):
        train(x, y, p, seed=7, checkpoint=ck, quiet=True)


# -- the proof that guidance works: a toy 2-D mixture with a known score -----------------------------
@pytest.fixture(scope="module")
def toy_model():
    """Two Gaussian modes at x0 = ±1.5; the score is high (0.9) on the right mode, low (0.1) on the left."""
    rng = np.random.default_rng(0)
    n = 4000
    right = rng.uniform(size=n) < 0.5
    x = np.stack([np.where(right, 1.5, -1.5) + 0.3 * rng.normal(size=n), 0.5 * rng.normal(size=n)], 1)
    w = np.where(right, 0.9, 0.1) + 0.02 * rng.normal(size=n)
    norm = Normalizer(np.zeros(2, np.float32), np.ones(2, np.float32), float(w.mean()), float(w.std()))
    p = get_profile("demo", width=64, blocks=2, dim_t=32, fourier_dim=16, batch_size=256, train_steps=1500,
                    steps_per_call=500, sample_steps=16, sample_batch=1000)
    state, module, losses = train(x.astype(np.float32), norm.normalize_y(w), p, seed=0, quiet=True)
    assert losses[-100:].mean() < losses[:100].mean()
    return module, state.ema, p, norm


def _toy_samples(toy_model, score, guidance, seed=1, n=1000):
    module, params, p, norm = toy_model
    return sample_normalized(module, params, norm.normalize_y(np.full(n, score)), p, guidance, seed=seed)


def test_guided_samples_land_in_the_high_score_region(toy_model):
    high = _toy_samples(toy_model, 0.9, 1.2)
    low = _toy_samples(toy_model, 0.1, 1.2)
    assert (high[:, 0] > 0).mean() > 0.9
    assert (low[:, 0] < 0).mean() > 0.9
    assert np.abs(np.abs(high[:, 0]) - 1.5).mean() < 0.5  # on the mode, not between the modes


def test_unconditional_samples_follow_the_data(toy_model):
    u = _toy_samples(toy_model, 0.9, 0.0)  # w = 0: y is ignored
    assert 0.3 < (u[:, 0] > 0).mean() < 0.7
    assert u[:, 1].std() == pytest.approx(0.5, rel=0.25)
    np.testing.assert_array_equal(u, _toy_samples(toy_model, 0.1, 0.0))


def test_same_noise_different_condition_gives_different_samples(toy_model):
    a, b = _toy_samples(toy_model, 0.9, 1.2), _toy_samples(toy_model, 0.1, 1.2)
    np.testing.assert_array_equal(a, _toy_samples(toy_model, 0.9, 1.2))  # same seed: same samples
    assert np.abs(a[:, 0] - b[:, 0]).mean() > 1.0


# -- end to end on transitions -----------------------------------------------------------------------
def test_train_and_generate_and_cli(tmp_path, capsys):
    data = tiny(300, obs_dim=3, action_dim=2, seed=1)
    scores = np.random.default_rng(0).uniform(0.2, 1.0, len(data)).astype(np.float32)
    synth, y = train_and_generate(data, scores, "demo", seed=0, num_samples=40, quiet=True, **TINY,
                                  action_bounds=(-0.5, 0.5))
    assert isinstance(synth, Transitions) and len(synth) == 40 and synth.obs_dim == 3 and synth.action_dim == 2
    assert set(np.unique(synth.terminals)) <= {0.0, 1.0} and np.abs(synth.actions).max() <= 0.5
    assert y.min() >= np.percentile(scores, 90) - 1e-6 and y.max() <= scores.max() + 1e-6
    assert synth.metadata["guidance"] == 1.2

    src, sc, out = tmp_path / "src.hdf5", tmp_path / "gap.npz", tmp_path / "syn.hdf5"
    write_hdf5(data, src)
    np.savez(sc, scores=scores)
    args = ["diffuse", "--source", str(src), "--scores", str(sc), "--out", str(out), "--samples", "40",
            "--train-steps", "20", "--guidance", "0", "--quiet", "--json", "--model-out", str(tmp_path / "m.msgpack"),
            *[f"--set={k}={v}" for k, v in TINY.items() if k != "train_steps"]]
    assert main(args) == 0
    assert '"n": 40' in capsys.readouterr().out
    back = load(out)
    assert len(back) == 40 and back.metadata["guidance"] == 0.0
    with h5py.File(out) as f:
        assert f["scores"].shape == (40,)
    assert read_scores(out, n=40).min() >= np.percentile(scores, 90) - 1e-6
    model = DiffusionModel.load(tmp_path / "m.msgpack")
    s1, _ = generate(model, scores, n=40, quiet=True)
    s2, _ = generate(model, scores, n=40, quiet=True)
    np.testing.assert_array_equal(s1.observations, s2.observations)
    npz = tmp_path / "syn.npz"
    assert main(args[:5] + ["--out", str(npz)] + args[7:]) == 0  # a second run reuses the cached checkpoint
    with np.load(npz) as z:
        assert z["scores"].shape == (40,) and z["observations"].shape == (40, 3)
