"""The baselines and DmC's ablations: each treatment does what the paper says, the learned gap
estimators learn on tiny budgets, and every algorithm runs end to end through dmc.experiments.run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmc.agents import Treatment
from dmc.agents.bosa import bosa_q_loss
from dmc.agents.srpo import SRPOConfig, init_srpo, make_srpo_update, srpo_bonus
from dmc.agents.state import IQLState
from dmc.agents.treatments import keep_top
from dmc.behavior import random_policy, rollout
from dmc.data import write_hdf5
from dmc.errors import DmcError
from dmc.experiments import ALGOS, get_algo, get_run_profile, run

from helpers import tiny


def auc(high, low) -> float:
    """P(a random ``high`` > a random ``low``)."""
    high, low = np.asarray(high)[:, None], np.asarray(low)[None, :]
    return float((high > low).mean() + 0.5 * (high == low).mean())


# -- treatments on tiny batches ---------------------------------------------------------------------
def batch(w, rew=None):
    w = jnp.asarray(w, jnp.float32)
    n = len(w)
    return {"obs": jnp.zeros((n, 2)), "act": jnp.zeros((n, 1)), "nxt": jnp.zeros((n, 2)), "done": jnp.zeros(n),
            "rew": jnp.ones(n) if rew is None else jnp.asarray(rew, jnp.float32), "w": w}


def test_dara_penalises_source_like_transitions_and_clips_at_10():
    w = [-20.0, -1.0, 0.0, 2.0, 30.0]  # Delta_r: high = source-like
    out = Treatment("dara", alpha=0.1, clip=10.0).apply(batch(w))
    np.testing.assert_allclose(out["rew"], [1 + 1.0, 1.1, 1.0, 0.8, 1 - 1.0], rtol=1e-6)
    np.testing.assert_allclose(out["omega"], np.ones(5))
    assert "w" not in out


def test_igdf_keeps_exactly_the_top_75_percent_weighted_by_alpha_h():
    h = np.array([0.9, 0.1, 0.5, 0.3, 0.7, 0.2, 0.8, 0.6])
    omega = np.asarray(Treatment("igdf", xi=0.25, alpha=2.0).omega(jnp.asarray(h)))
    kept = h >= np.sort(h)[2]  # the 6 highest of 8
    assert (omega > 0).sum() == 6
    np.testing.assert_allclose(omega, np.where(kept, 2.0 * h, 0.0), rtol=1e-6)
    big = jnp.asarray(np.random.default_rng(0).uniform(size=128))
    assert int((Treatment("igdf", xi=0.25).omega(big) > 0).sum()) == 96


def test_otdf_keeps_the_top_80_percent_weighted_by_exp_of_minmax_deviation():
    d = np.array([-0.9, -0.1, -0.5, -0.3, -0.7, -0.2, -0.8, -0.6, -0.4, -1.0])
    omega = np.asarray(Treatment("otdf", xi=0.2).omega(jnp.asarray(d)))
    d_hat = (d - d.max()) / (d.max() - d.min())  # in [-1, 0]
    kept = d >= np.sort(d)[2]  # drop the two farthest
    assert (omega > 0).sum() == 8
    np.testing.assert_allclose(omega, np.where(kept, np.exp(d_hat), 0.0), rtol=1e-6)
    assert omega.max() == pytest.approx(1.0)


def test_bosa_filter_zeroes_td_on_unsupported_transitions_and_adds_the_value_penalty():
    w = jnp.log(jnp.array([0.001, 0.5, 2.0, 0.009, 0.011]))  # relative target-dynamics likelihoods
    omega = Treatment("bosa").omega(w)
    np.testing.assert_allclose(omega, [0, 1, 1, 0, 1])
    # L_mix by hand: 2 source rows (the first unsupported), 2 target rows, 2 heads
    q = jnp.array([[1.0, 2.0, 3.0, 4.0], [1.5, 2.5, 2.0, 5.0]])
    target = jnp.array([0.0, 0.0, 1.0, 1.0])
    om = jnp.array([0.0, 1.0])
    h1 = (0 * 1.0**2 + 2.0**2) / 2 + (2.0**2 + 3.0**2) / 2 + 0.1 * (1.0 + 2.0) / 2
    h2 = (0 * 1.5**2 + 2.5**2) / 2 + (1.0**2 + 4.0**2) / 2 + 0.1 * (1.5 + 2.5) / 2
    assert float(bosa_q_loss(q, target, om, 2, 0.1)) == pytest.approx(h1 + h2, rel=1e-6)


def test_dmc_filter_only_is_the_unweighted_indicator():
    w = jnp.array([0.9, 0.1, 0.5, 0.3, 0.7, 0.2])
    np.testing.assert_allclose(Treatment("dmc-filter", xi=0.5).omega(w), [1, 0, 1, 0, 1, 0])
    np.testing.assert_allclose(Treatment("dmc", xi=0.5).omega(w), [0.9, 0, 0.5, 0, 0.7, 0])


def test_keep_top_and_unknown_kind():
    np.testing.assert_array_equal(keep_top(jnp.array([3.0, 1.0, 2.0, 0.0]), 0.5), [1, 0, 1, 0])
    with pytest.raises(ValueError, match="unknown treatment"):
        Treatment("nope")


def test_srpo_raises_the_rewards_of_high_discriminator_states():
    assert float(srpo_bonus(jnp.array(0.5), SRPOConfig(coef=0.1))) == pytest.approx(0.1)
    assert float(srpo_bonus(jnp.array(0.9), SRPOConfig(coef=0.1))) == pytest.approx(0.9, rel=1e-5)
    assert float(srpo_bonus(jnp.array(0.9999), SRPOConfig(coef=0.1, max_ratio=10.0))) == pytest.approx(1.0)

    # V(s) = s[0]: the states with the larger first coordinate are the "real" (high-value) half
    from flax.training.train_state import TrainState
    import optax

    v = TrainState.create(apply_fn=lambda p, o: o[:, 0], params={}, tx=optax.identity())

    def fake_iql(state, src, tar):  # report the rewards IQL would see
        return state, {"rew": src["rew"]}

    cfg = SRPOConfig(hidden=(16,), lr=1e-2)
    iql = IQLState(key=jax.random.PRNGKey(1), step=0, actor=None, q=None, q_target=None, v=v)  # only V is read
    state = init_srpo(jax.random.PRNGKey(0), 2, iql, cfg)
    update = jax.jit(make_srpo_update(fake_iql, cfg))
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(32, 2)), jnp.float32)
    src = {"obs": obs, "act": jnp.zeros((32, 1)), "rew": jnp.zeros(32), "nxt": obs, "done": jnp.zeros(32),
           "omega": jnp.ones(32)}
    tar = {k: x[:8] for k, x in src.items() if k != "omega"}
    for _ in range(200):
        state, metrics = update(state, src, tar)
    bonus = np.asarray(metrics["rew"])  # rewards were 0, so these are the bonuses
    assert float(metrics["srpo_bonus"]) == pytest.approx(bonus.mean(), rel=1e-5)
    high = np.asarray(obs[:, 0]) > np.median(np.asarray(obs[:, 0]))
    assert (bonus > 0).all()
    assert bonus[high].mean() > 3 * bonus[~high].mean()
    assert auc(bonus[high], bonus[~high]) > 0.9


# -- learned estimators on tiny budgets ------------------------------------------------------------
@pytest.fixture(scope="module")
def domains():
    """Random-policy rollouts in the source (gravity 1) and target (gravity 0.5) Hopper; 800 to fit, 400 held out."""
    src = rollout("hopper-source", random_policy(3), size=1200, seed=0)
    tar = rollout("hopper-gravity", random_policy(3), size=1200, seed=1)
    return {"src": src.select(slice(0, 800)), "src_held": src.select(slice(800, None)),
            "tar": tar.select(slice(0, 800)), "tar_held": tar.select(slice(800, None))}


def test_domain_classifier_penalty_is_higher_on_held_out_source(domains):
    from dmc.gap.classifier import ClassifierConfig, classifier_score, train_domain_classifiers

    # input noise 0.1, not DARA's 1.0: with 1000 steps on 800 rows the noisy classifiers learn ~nothing
    clf = train_domain_classifiers(domains["src"], domains["tar"], ClassifierConfig(hidden=(32, 32), steps=1000,
                                                                                    noise=0.1), seed=0, chunk=250)
    assert clf.losses[-1] < clf.losses[0]
    p_src, p_tar = clf.penalty(domains["src_held"]), clf.penalty(domains["tar_held"])
    assert p_src.mean() > p_tar.mean()
    assert auc(p_src, p_tar) > 0.57  # 0.62 when written
    w = classifier_score(np.concatenate([p_src, p_tar]))
    assert w.max() == pytest.approx(1.0) and w.min() > 0
    assert w[: len(p_src)].mean() < w[len(p_src):].mean()


def test_contrastive_score_is_higher_on_held_out_target(domains):
    from dmc.gap.contrastive import ContrastiveConfig, train_contrastive

    enc = train_contrastive(domains["src"], domains["tar"], ContrastiveConfig(hidden=(32, 32), dim=16, steps=1000),
                            seed=0, chunk=250)
    assert enc.losses[-1] < enc.losses[0]
    h_src, h_tar = enc.score(domains["src_held"]), enc.score(domains["tar_held"])
    assert ((h_src > 0) & (h_src < 1)).all()
    assert auc(h_tar, h_src) > 0.65  # 0.75 when written


def test_dynamics_ensemble_gives_target_transitions_higher_likelihood(domains):
    from dmc.gap.dynamics import DynamicsConfig, train_dynamics

    model = train_dynamics(domains["tar"], DynamicsConfig(ensemble=2, hidden=64, steps=2000), seed=0, chunk=500)
    assert model.losses[-1] < model.losses[0]
    s_src, s_tar = model.score(domains["src_held"]), model.score(domains["tar_held"])
    assert abs(np.median(model.score(domains["tar"]))) < 1e-4  # relative to the target data's median
    assert auc(s_tar, s_src) > 0.57  # 0.63 when written
    assert np.median(s_tar) > np.median(s_src)


def test_ot_deviation_is_higher_for_source_rows_near_the_target():
    from dmc.gap.transport import TransportConfig, ot_deviation

    rng = np.random.default_rng(0)
    tar = tiny(200, seed=1)
    near = tar.select(slice(0, 100))
    near = near.replace(observations=near.observations + 0.05 * rng.normal(size=near.observations.shape))
    far = tiny(100, seed=2)
    far = far.replace(observations=far.observations + 3.0, next_observations=far.next_observations - 3.0)
    from dmc.data import concatenate

    src = concatenate([near, far])
    d = ot_deviation(src, tar, TransportConfig(chunk=64))  # uneven chunks: 64, 64, 64, 8
    assert d.shape == (200,) and (d <= 1e-6).all()
    assert auc(d[:100], d[100:]) > 0.95


def test_ot_deviation_resumes_from_the_chunks_it_saved(tmp_path, capsys):
    """A stopped OT run goes on from its saved chunks: a saved chunk is loaded (not solved again), a
    missing or malformed one is solved, and a folder of another OT problem is refused."""
    from dmc.gap.transport import TransportConfig, ot_deviation

    src, tar, cfg = tiny(200, seed=3), tiny(120, seed=4), TransportConfig(chunk=64)  # chunks 64, 64, 64, 8
    full = ot_deviation(src, tar, cfg)
    folder = tmp_path / "ot"
    np.testing.assert_array_equal(ot_deviation(src, tar, cfg, resume_dir=folder), full)
    assert sorted(f.name for f in folder.iterdir()) == ["chunk-00000.npy", "chunk-00001.npy", "chunk-00002.npy",
                                                        "chunk-00003.npy", "chunks.json"]
    np.save(folder / "chunk-00001.npy", np.full(64, -7.0, np.float32))  # a marker: loaded, never solved
    (folder / "chunk-00002.npy").unlink()  # as if the run had stopped after chunk 1
    np.save(folder / "chunk-00003.npy", np.zeros(5, np.float32))  # the wrong length: solved again
    (folder / "chunk-00000.npy").write_bytes((folder / "chunk-00000.npy").read_bytes()[:100])  # truncated: again
    d = ot_deviation(src, tar, cfg, resume_dir=folder)
    assert (d[64:128] == -7.0).all()
    np.testing.assert_array_equal(np.delete(d, np.s_[64:128]), np.delete(full, np.s_[64:128]))
    err = capsys.readouterr().err
    assert "chunk-00003.npy: not 8 finite float32 values" in err and "chunk-00000.npy: not 64" in err
    assert np.load(folder / "chunk-00003.npy").shape == (8,)
    with pytest.raises(DmcError, match=r"chunks.json was written for another OT problem .*'chunk': \(64, 32\)"):
        ot_deviation(src, tar, TransportConfig(chunk=32), resume_dir=folder)
    with pytest.raises(DmcError, match=r"'n_source': \(200, 150\)"):
        ot_deviation(src.select(slice(0, 150)), tar, cfg, resume_dir=folder)


def test_a_stopped_transport_scores_stage_resumes_and_leaves_only_its_scores(tmp_path, monkeypatch):
    """The pipeline's scores stage keeps the OT chunks of a run that stopped and solves only the rest."""
    import dmc.gap.transport as transport
    from dmc.experiments.cache import stage_folder
    from dmc.experiments.pipeline import _stage_scores
    from dmc.gap.estimators import estimator_config

    monkeypatch.setenv("DMC_HOME", str(tmp_path / "home"))
    src, tar, p = tiny(200, seed=3), tiny(120, seed=4), get_run_profile("demo", ot_chunk=64)
    hashes = {"source": "s" * 64, "target": "t" * 64}
    full = transport.ot_deviation(src, tar, transport.TransportConfig(chunk=64))
    real, solved = transport._solver, []

    def counting_solver(stop_after):
        def make(cfg):
            solve = real(cfg)

            def counted(x, y):
                if len(solved) == stop_after:
                    raise KeyboardInterrupt  # the process is stopped mid-stage
                solved.append(len(x))
                return solve(x, y)
            return counted
        return make

    monkeypatch.setattr(transport, "_solver", counting_solver(stop_after=2))
    with pytest.raises(KeyboardInterrupt):
        _stage_scores("transport", src, tar, hashes, p, quiet=True)
    folder = stage_folder("scores", estimator_config("transport", p), hashes)
    assert not (folder / "stage.json").exists()
    assert sorted(f.name for f in (folder / "partial").glob("chunk-*.npy")) == ["chunk-00000.npy", "chunk-00001.npy"]

    solved.clear()
    monkeypatch.setattr(transport, "_solver", counting_solver(stop_after=None))
    scores, _ = _stage_scores("transport", src, tar, hashes, p, quiet=True)
    assert solved == [64, 8]  # chunks 2 and 3 only
    np.testing.assert_array_equal(scores, full)
    assert sorted(f.name for f in folder.iterdir() if not f.name.startswith(".")) == ["scores.npy", "stage.json"]


def test_estimator_registry(domains):
    from dmc.gap.estimators import ESTIMATORS, estimate, estimator_config

    p = get_run_profile("demo", ot_chunk=400)
    est = estimate("transport", domains["src_held"], domains["tar"], p)
    assert est.values.shape == (400,) and np.allclose(est.gap_like, -est.values)
    assert estimator_config("knn", p) == {"estimator": "knn", "k": 5, "exact": False}
    assert estimator_config("classifier", p, seed=3)["seed"] == 3
    assert "seed" not in estimator_config("transport", p, seed=3)
    assert {a.estimator for a in ALGOS.values()} - {None} <= set(ESTIMATORS)
    with pytest.raises(DmcError, match="unknown gap estimator"):
        estimate("nope", domains["src"], domains["tar"], p)


def test_algos_are_registered():
    assert get_algo("dmc-no-diffusion") is get_algo("dmc-k")
    assert get_algo("otdf").lambda_for("gravity") == 0.5 and get_algo("otdf").lambda_for("kinematic") == 0.1
    assert get_algo("dara").treatment.alpha == 0.1 and get_algo("igdf").treatment.xi == 0.25
    with pytest.raises(DmcError, match="unknown algorithm"):
        get_algo("cql")


# -- end to end ------------------------------------------------------------------------------------
@pytest.fixture
def files(random_policy_files):
    return random_policy_files


TINY = dict(iql_steps=200, eval_every=100, eval_episodes=1, cvae_steps=50, cvae_hidden=32, hidden=(32, 32),
            estimator_hidden=(32, 32), classifier_steps=100, contrastive_steps=100, contrastive_dim=8, ot_chunk=300,
            dynamics_ensemble=2, dynamics_steps=100, dynamics_hidden=32,
            diffusion_overrides={"train_steps": 50, "width": 32, "blocks": 1, "num_samples": 200, "sample_steps": 4,
                                 "steps_per_call": 50, "batch_size": 64, "sample_batch": 200})

E2E = ["iql", "dara", "bosa", "srpo", "igdf", "otdf", "dmc", "dmc-k", "dmc-upsample-target", "dmc-no-guidance",
       "dmc-classifier", "dmc-no-q-weight", "iql-target", "dmc-official", "bc-target", "dmc-robust"]


@pytest.mark.parametrize("algo", E2E)
def test_end_to_end(algo, files, tmp_path):
    p = get_run_profile("demo", **TINY)
    rec = run("hopper-gravity-m-m", algo, p, seed=0, source=files / "source.hdf5", target=files / "target.hdf5",
              runs_dir=tmp_path, quiet=True)
    a = get_algo(algo)
    assert rec["algo"] == algo and rec["learner"] == a.learner
    assert [r["step"] for r in rec["curve"]] == [100, 200]
    assert np.isfinite(rec["normalized_score"]["last"])
    assert ("diffusion" in rec["stage_seconds"]) == a.diffusion
    assert rec["cvae_lambda"] == a.lambda_for("gravity")
    assert (tmp_path / f"hopper-gravity-m-m-{algo}-{p.name}-s0" / "result.json").exists()


def test_every_algorithm_has_an_end_to_end_test():
    assert set(E2E) == set(ALGOS)


def test_the_target_only_reference_never_sees_the_source(files, tmp_path):
    """Two different source files give bitwise the same iql-target run; plain iql differs."""
    other = tmp_path / "other_source.hdf5"
    write_hdf5(rollout("hopper-source", random_policy(3), size=600, seed=7), other)
    p = get_run_profile("demo", **TINY)
    curves = {}
    for algo in ("iql-target", "iql"):
        for name, src in (("a", files / "source.hdf5"), ("b", other)):
            rec = run("hopper-gravity-m-m", algo, p, seed=0, source=src, target=files / "target.hdf5",
                      runs_dir=tmp_path, name=f"{algo}-{name}", quiet=True)
            curves[algo, name] = [(r["step"], r["return_mean"]) for r in rec["curve"]]
    assert curves["iql-target", "a"] == curves["iql-target", "b"]
    assert curves["iql", "a"] != curves["iql", "b"]


def test_a_target_only_run_never_makes_or_loads_the_source(files, tmp_path, monkeypatch):
    """No source file given and none made: iql-target reads the target alone (the record says so)."""
    import dmc.experiments.pipeline as pipeline

    def no_source(*a, **k):
        raise AssertionError("a target-only run asked for a source dataset")

    monkeypatch.setattr(pipeline, "dataset_path", no_source)
    p = get_run_profile("demo", **TINY)
    rec = run("hopper-gravity-m-m", "iql-target", p, seed=0, target=files / "target.hdf5", runs_dir=tmp_path,
              quiet=True)
    assert rec["inputs"]["source"] is None and rec["source_file"] is None
    with_source = run("hopper-gravity-m-m", "iql-target", p, seed=0, source=files / "source.hdf5",
                      target=files / "target.hdf5", runs_dir=tmp_path, name="given", quiet=True)
    assert with_source["curve"] == rec["curve"]  # the source never mattered


def test_bc_target_is_iql_target_at_beta_zero(files, tmp_path):
    """bc-target is the same run as iql-target with learner.beta=0, under the plain profile's name
    (so it is a column of its own in the tables); setting its beta otherwise is refused."""
    p = get_run_profile("demo", **TINY)
    common = dict(seed=0, source=files / "source.hdf5", target=files / "target.hdf5", runs_dir=tmp_path, quiet=True)
    bc = run("hopper-gravity-m-m", "bc-target", p, **common)
    ref = run("hopper-gravity-m-m", "iql-target", get_run_profile(p, learner_overrides={"beta": 0.0}), **common)
    awr = run("hopper-gravity-m-m", "iql-target", p, **common)
    assert bc["profile"] == p.name and ref["profile"] != p.name
    assert bc["learner_config"]["beta"] == 0.0 and awr["learner_config"]["beta"] == 3.0
    assert [r["return_mean"] for r in bc["curve"]] == [r["return_mean"] for r in ref["curve"]]
    assert [r["target_action_mse"] for r in bc["curve"]] != [r["target_action_mse"] for r in awr["curve"]]
    with pytest.raises(DmcError, match=r"--algo bc-target fixes learner.beta=0; got learner.beta=3"):
        run("hopper-gravity-m-m", "bc-target", get_run_profile(p, learner_overrides={"beta": 3.0}), **common)
