"""The policy as the product (part 1): every run exports its final and best actor with a card,
``dmc.load_policy`` gives back the training-time action, and ``dmc eval`` of an exported policy
reproduces the run's own evaluations."""

from __future__ import annotations

import importlib.util
import json
import shutil

import jax
import numpy as np
import pytest
from flax import serialization

import dmc
from dmc.behavior.policies import WEIGHTS
from dmc.cli import main
from dmc.data import load
from dmc.errors import DmcError
from dmc.experiments import get_run_profile, run
from dmc.policy import BEST_FILE, CARD_FILE, POLICY_FILE

TINY = dict(iql_steps=200, eval_every=100, eval_episodes=2, hidden=(32, 32), cvae_steps=30, cvae_hidden=32)
EXPORTS = (POLICY_FILE, BEST_FILE, CARD_FILE)


@pytest.fixture(scope="module")
def profile():
    return get_run_profile("demo", **TINY)


def _run(files, profile, runs, **kw):
    return run("hopper-gravity-m-m", "iql", profile, 0, source=files / "source.hdf5", target=files / "target.hdf5",
               runs_dir=runs, quiet=True, **kw)


@pytest.fixture(scope="module")
def done(random_policy_files, profile, tmp_path_factory):
    """One finished tiny IQL run: (record, run folder, runs dir)."""
    runs = tmp_path_factory.mktemp("runs")
    rec = _run(random_policy_files, profile, runs)
    return rec, runs / f"hopper-gravity-m-m-iql-{profile.name}-s0", runs


def _checkpoint_state(folder, rec):
    """The run's final learner state and its best actor, restored from its checkpoint."""
    from dmc.agents import make_learner
    from dmc.train.checkpoint import load

    template, _ = make_learner("iql", jax.random.PRNGKey(0), 11, 3, hidden=TINY["hidden"], steps=TINY["iql_steps"],
                               cvae_lambda=rec["cvae_lambda"])
    state, curves, best = load(folder / "checkpoint.msgpack", template, vmapped=False)
    return state, curves[0], best[0]


def _eval_json(capsys, *argv) -> dict:
    capsys.readouterr()
    assert main(["eval", *map(str, argv), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_a_run_exports_its_final_and_best_actor_and_a_card(done):
    rec, folder, _ = done
    for name in EXPORTS:
        assert (folder / name).stat().st_size > 0, name
    card = json.loads((folder / CARD_FILE).read_text())
    assert {k: card[k] for k in ("task", "algo", "profile", "seed")} == \
        {"task": "hopper-gravity-m-m", "algo": "iql", "profile": rec["profile"], "seed": 0}
    assert (card["obs_dim"], card["act_dim"], card["hidden"]) == (11, 3, [32, 32])
    # the last layer holds the mean and the state-dependent log-std head: 2 x act_dim
    assert card["network"]["layers"] == [11, 32, 32, 6] and card["network"]["activation"] == "relu"
    assert card["network"]["log_std"] == "state"
    assert card["network"]["tanh_squash"] is True and card["obs_norm"] is None
    assert card["data"]["source_sha256"] == rec["inputs"]["source"]
    assert card["data"]["target_sha256"] == rec["inputs"]["target"]
    assert card["stamp"] == rec["stamp"]
    assert card["evaluation"] == {"domain": "hopper-gravity", "episodes": 2, "seed": 100_000,
                                  "max_episode_steps": 1000, "action": "deterministic"}
    last, scores = rec["curve"][-1], [r["normalized"] for r in rec["curve"]]
    assert card["final"] == {"file": POLICY_FILE, "step": 200, "normalized": last["normalized"],
                             "return_mean": last["return_mean"], "target_action_mse": last["target_action_mse"]}
    assert card["best"]["file"] == BEST_FILE and card["best"]["normalized"] == rec["normalized_score"]["best"]
    assert card["best"]["step"] == rec["curve"][scores.index(max(scores))]["step"]
    policy = dmc.load_policy(folder)
    assert policy.card == card and policy.which == "final" and policy.step == 200
    assert dmc.load_policy(folder, best=True).which == "best"


def test_load_policy_acts_exactly_as_the_training_time_policy_action(done, random_policy_files):
    from dmc.agents.iql import policy_action

    rec, folder, _ = done
    state, curve, best = _checkpoint_state(folder, rec)
    assert best is not None and best["step"] == json.loads((folder / CARD_FILE).read_text())["best"]["step"]
    obs = load(random_policy_files / "target.hdf5").observations[:64]
    act = jax.jit(lambda s, o: policy_action(s, o))  # what train_offline evaluates with
    final = dmc.load_policy(folder / POLICY_FILE)
    expected = np.asarray(act(state, obs))
    got = final(obs)
    assert isinstance(got, np.ndarray) and got.shape == (64, 3) and np.array_equal(got, expected)
    assert np.allclose(final(obs[0]), expected[0], atol=1e-6) and final(obs[0]).shape == (3,)
    best_state = state.replace(actor=state.actor.replace(params=best["actor"]))
    assert np.array_equal(dmc.load_policy(folder, best=True)(obs), np.asarray(act(best_state, obs)))
    with pytest.raises(DmcError, match="expected observations of shape"):
        final(obs[:, :5])


def test_dmc_eval_of_the_run_folder_reproduces_the_records_evaluations(done, capsys):
    rec, folder, _ = done
    last = rec["curve"][-1]
    out = _eval_json(capsys, folder, "--domain", "hopper-gravity", "--episodes", 2)
    assert (out["normalized"], out["return_mean"]) == (last["normalized"], last["return_mean"])
    assert (out["length_mean"], out["falls"]) == (last["length_mean"], last["falls"])  # the record keeps both
    assert (out["which"], out["step"], out["seed"]) == ("final", 200, 100_000)
    best = _eval_json(capsys, folder, "--domain", "hopper-gravity", "--episodes", 2, "--best")
    assert best["normalized"] == rec["normalized_score"]["best"] and best["which"] == "best"
    # any domain: in the source domain it is the loop's source-domain evaluation
    src = _eval_json(capsys, folder / POLICY_FILE, "--domain", "hopper-source")
    assert src["normalized"] == last["source_normalized"] and src["episodes"] == 2
    capsys.readouterr()
    assert main(["eval", str(folder), "--episodes", "2"]) == 0  # the text form, the card's domain
    text = capsys.readouterr().out
    assert "hopper-gravity" in text and f"normalized score {last['normalized']:.1f}" in text
    assert f"{last['falls']} of 2 fell" in text


def test_bad_policy_files_are_clean_errors_naming_the_file(done, tmp_path, capsys):
    _, folder, _ = done
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes((folder / POLICY_FILE).read_bytes()[:200])
    text = tmp_path / "notes.safetensors"
    text.write_text("not a policy")
    sac = WEIGHTS / "hopper-source" / "expert.safetensors"  # a bundled SAC actor: safetensors, not a dmc policy
    empty = tmp_path / "empty_run"
    empty.mkdir()
    cases = [([truncated], "not a readable safetensors file"), ([text], "not a readable safetensors file"),
             ([sac], "not a dmc policy"), ([tmp_path / "missing.safetensors"], "no such policy file"),
             ([empty], "no policy.safetensors"), ([folder / POLICY_FILE, "--best"], "picks policy_best"),
             ([folder, "--domain", "walker2d-source"], "cannot act in walker2d-source"),
             ([folder, "--domain", "nowhere"], "unknown domain"),
             ([folder, "--video", tmp_path / "v.gif"], "ending in .mp4")]
    for argv, message in cases:
        capsys.readouterr()
        assert main(["eval", *map(str, argv)]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("dmc eval: error: ") and message in err and "Traceback" not in err, (argv, err)
        if argv[0] != folder:
            assert str(argv[0]) in err, (argv, err)
    with pytest.raises(DmcError, match=str(truncated)):
        dmc.load_policy(truncated)


HAVE_ENCODER = importlib.util.find_spec("imageio_ffmpeg") is not None


@pytest.mark.skipif(not HAVE_ENCODER, reason="imageio-ffmpeg is not installed here: the missing-encoder test runs")
def test_video_writes_a_non_empty_mp4(done, tmp_path, capsys):
    _, folder, _ = done
    video = tmp_path / "hopper.mp4"
    rc = main(["eval", str(folder), "--episodes", "1", "--video", str(video), "--json"])
    out = capsys.readouterr()
    if rc == 2 and "rendering failed" in out.err:
        pytest.skip(f"no MuJoCo GL backend here: {out.err.strip()}")
    assert rc == 0, out.err
    raw = video.read_bytes()
    assert len(raw) > 1000 and raw[4:8] == b"ftyp"
    assert json.loads(out.out)["video"]["frames"] > 1


@pytest.mark.skipif(HAVE_ENCODER, reason="imageio-ffmpeg is installed here: the mp4-writing test runs")
def test_video_without_an_encoder_exits_2_saying_what_to_install(done, tmp_path, capsys):
    _, folder, _ = done
    video = tmp_path / "hopper.mp4"
    assert main(["eval", str(folder), "--video", str(video)]) == 2
    err = capsys.readouterr().err
    assert "imageio-ffmpeg" in err and "pip install" in err and "Traceback" not in err
    assert not video.exists()


def _fake_encoder(frames: list):
    """A stand-in for imageio-ffmpeg's ``write_frames``: keeps the frames' shapes, writes one byte each."""

    def write_frames(path, size, **kw):
        while True:
            try:
                frame = yield
            except GeneratorExit:
                with open(path, "wb") as f:
                    f.write(b"\0" * len(frames))
                return
            if frame is not None:
                frames.append((frame.shape, frame.dtype, size))

    return lambda: write_frames


def test_the_video_path_films_one_episode_offscreen(done, tmp_path, monkeypatch):
    """The rendering loop, with a stand-in encoder (the real one is tested above where it is installed)."""
    import dmc.policy

    _, folder, _ = done
    frames: list = []
    monkeypatch.setattr(dmc.policy, "video_encoder", _fake_encoder(frames))
    monkeypatch.setenv("MUJOCO_GL", "egl")
    try:
        out = dmc.policy.record_video(folder, "hopper-gravity", tmp_path / "v.mp4", width=64, height=48)
    except DmcError as e:
        pytest.skip(f"no MuJoCo GL backend here: {e}")
    assert out["frames"] == len(frames) > 1 and out["fps"] == 125
    assert frames[0] == ((48, 64, 3), np.dtype(np.uint8), (64, 48))
    assert (tmp_path / "v.mp4").stat().st_size == len(frames)


def test_a_gl_backend_that_cannot_render_is_one_clean_error(done, tmp_path, monkeypatch, capsys):
    import dmc.policy

    _, folder, _ = done
    monkeypatch.setattr(dmc.policy, "video_encoder", _fake_encoder([]))
    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    capsys.readouterr()
    assert main(["eval", str(folder), "--episodes", "1", "--video", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err
    assert "rendering failed with MUJOCO_GL=nonsense" in err and "apt-get install" in err
    assert "Traceback" not in err and "Exception ignored" not in err and not (tmp_path / "v.mp4").exists()


@pytest.mark.parametrize("n", [1, 2])
def test_the_loop_keeps_each_seeds_best_actor_across_a_resume(random_policy_files, tmp_path, monkeypatch, n):
    """Scripted evaluations (seed 0 best at step 200, seed 1 at step 100): the best actor is the actor
    of that evaluation, and a run resumed from the checkpoint still returns it."""
    import dmc.train.loop as loop
    from dmc.agents import make_learner
    from dmc.agents.treatments import Treatment
    from dmc.train import TrainConfig, train_offline_seeds

    scripted, calls = {0: [1.0, 9.0, 3.0], 1: [5.0, 2.0, 4.0]}, []

    def fake_evaluate(domain, act, episodes, **kw):
        v = scripted[len(calls) % n][len(calls) // n]
        calls.append(v)
        return {"return_mean": v, "return_std": 0.0, "normalized": v, "normalized_std": 0.0}

    monkeypatch.setattr(loop, "evaluate_policy", fake_evaluate)
    src, tar = load(random_policy_files / "source.hdf5"), load(random_policy_files / "target.hdf5")
    learners = [make_learner("iql", jax.random.PRNGKey(s), 11, 3, hidden=(32, 32), steps=300, cvae_lambda=0.0)
                for s in range(n)]
    args = ([s for s, _ in learners], learners[0][1], [src] * n, [np.ones(len(src), np.float32)] * n, [tar] * n,
            "hopper-gravity", Treatment("uniform"))
    first = train_offline_seeds(*args, TrainConfig(steps=200, eval_every=100, eval_episodes=1), tmp_path, quiet=True)
    second = train_offline_seeds(*args, TrainConfig(steps=300, eval_every=100, eval_episodes=1), tmp_path, quiet=True)
    assert len(calls) == 3 * n  # the second call resumed at step 200 and evaluated once

    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    assert first[0].best_step == second[0].best_step == 200
    assert same(first[0].best_actor, first[0].state.actor.params)  # the actor evaluated at step 200
    assert same(second[0].best_actor, first[0].state.actor.params)
    assert not same(second[0].best_actor, second[0].state.actor.params)
    if n == 2:
        assert first[1].best_step == second[1].best_step == 100
        assert not same(first[1].best_actor, first[1].state.actor.params)
        assert same(second[1].best_actor, first[1].best_actor)


def test_a_resumed_run_says_where_it_resumed_and_its_clock_spans_both_processes(random_policy_files, tmp_path,
                                                                                monkeypatch):
    """A long run trains across processes: its curve's "seconds" must add them up, not restart."""
    import types

    import dmc.train.loop as loop
    from dmc.agents import make_learner
    from dmc.agents.treatments import Treatment
    from dmc.train import TrainConfig, train_offline

    clock = iter([0.0, 10.0, 20.0, 100.0, 107.0])  # first process: start, two rows; second: start, one row
    monkeypatch.setattr(loop, "time", types.SimpleNamespace(time=lambda: next(clock)))
    monkeypatch.setattr(loop, "evaluate_policy", lambda *a, **k: {"return_mean": 1.0, "return_std": 0.0,
                                                                  "normalized": 1.0, "normalized_std": 0.0})
    src, tar = load(random_policy_files / "source.hdf5"), load(random_policy_files / "target.hdf5")
    state, update = make_learner("iql", jax.random.PRNGKey(0), 11, 3, hidden=(32, 32), steps=300, cvae_lambda=0.0)
    args = (state, update, src, np.ones(len(src), np.float32), tar, "hopper-gravity", Treatment("uniform"))
    first = train_offline(*args, TrainConfig(steps=200, eval_every=100, eval_episodes=1), tmp_path, quiet=True)
    second = train_offline(*args, TrainConfig(steps=300, eval_every=100, eval_episodes=1), tmp_path, quiet=True)
    assert first.resumed_at == 0 and second.resumed_at == 200
    assert [r["seconds"] for r in second.curve] == [10.0, 20.0, 27.0]


def _rewrite_payload(ckpt, change) -> None:
    """Rewrite a checkpoint's payload through ``change`` (keeping its self-hash valid)."""
    import hashlib

    blob = serialization.msgpack_restore(ckpt.read_bytes())
    payload = serialization.msgpack_serialize(change(serialization.msgpack_restore(blob["payload"])))
    ckpt.write_bytes(serialization.msgpack_serialize({"sha256": hashlib.sha256(payload).hexdigest(),
                                                      "payload": payload}))


def test_a_rerun_resumes_from_the_checkpoint_and_exports_identical_files(done, random_policy_files, profile,
                                                                         tmp_path, capsys):
    rec, folder, _ = done
    payload = serialization.msgpack_restore(serialization.msgpack_restore(
        (folder / "checkpoint.msgpack").read_bytes())["payload"])
    card = json.loads((folder / CARD_FILE).read_text())
    assert int(payload["best"]["0"]["step"]) == card["best"]["step"]  # the checkpoint holds the best actor
    copy = tmp_path / "runs" / folder.name  # rerun a copy: the module's run folder stays as it was
    shutil.copytree(folder, copy)
    before = {name: (copy / name).read_bytes() for name in EXPORTS}
    again = _run(random_policy_files, profile, tmp_path / "runs")
    assert again["curve"] == rec["curve"]
    assert {name: (copy / name).read_bytes() for name in EXPORTS} == before

    # a checkpoint without its best actors (an older layout) is not resumed: the run trains again from
    # step 0 and exports the same files
    _rewrite_payload(copy / "checkpoint.msgpack", lambda p: {k: v for k, v in p.items() if k != "best"})
    capsys.readouterr()
    _run(random_policy_files, profile, tmp_path / "runs")
    assert "starting the training over from step 0" in capsys.readouterr().err
    assert {name: (copy / name).read_bytes() for name in EXPORTS} == before


def test_each_vmapped_seed_exports_into_its_own_folder(random_policy_files, profile, tmp_path, capsys):
    from dmc.experiments import run_seeds

    recs = run_seeds("hopper-gravity-m-m", "iql", profile, [0, 1], source=random_policy_files / "source.hdf5",
                     target=random_policy_files / "target.hdf5", runs_dir=tmp_path, quiet=True)
    for rec in recs:
        folder = tmp_path / f"hopper-gravity-m-m-iql-{profile.name}-s{rec['seed']}"
        assert all((folder / name).exists() for name in EXPORTS)
        assert dmc.load_policy(folder).card["seed"] == rec["seed"]
        out = _eval_json(capsys, folder, "--episodes", 2)
        assert out["normalized"] == rec["curve"][-1]["normalized"]
    assert not (tmp_path / f"hopper-gravity-m-m-iql-{profile.name}-seeds0-1" / POLICY_FILE).exists()


def test_obs_norm_trains_on_normalised_data_and_the_export_normalises_raw_observations(random_policy_files,
                                                                                        profile, tmp_path, capsys,
                                                                                        monkeypatch):
    """``--set obs_norm=true``: the learner sees (obs - mean) / std of the real source ∪ target rows,
    the card stores them, and ``dmc eval`` of the export (raw simulator observations) reproduces the
    run's evaluations; without the normaliser the same actor acts differently."""
    import dmc.experiments.pipeline as pipeline
    from dmc.data.obs_norm import ObsNormalizer

    seen = {}
    real = pipeline.train_offline

    def spy(*a, **kw):
        seen["src"], seen["norm"] = a[2], kw["obs_norm"]
        return real(*a, **kw)

    monkeypatch.setattr(pipeline, "train_offline", spy)
    p = get_run_profile(profile, obs_norm=True)
    rec = _run(random_policy_files, p, tmp_path)
    folder = tmp_path / f"hopper-gravity-m-m-iql-{p.name}-s0"
    src, tar = load(random_policy_files / "source.hdf5"), load(random_policy_files / "target.hdf5")
    both = np.concatenate([src.observations, tar.observations])
    np.testing.assert_allclose(seen["norm"].mean, both.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(seen["src"].observations, (src.observations - seen["norm"].mean) / seen["norm"].std,
                               rtol=1e-5, atol=1e-5)
    assert abs(float(seen["src"].observations.mean())) < 0.5  # normalised, not raw
    card = json.loads((folder / CARD_FILE).read_text())
    assert np.allclose(card["obs_norm"]["mean"], seen["norm"].mean) and rec["budgets"]["obs_norm"] is True
    last = rec["curve"][-1]
    out = _eval_json(capsys, folder, "--domain", "hopper-gravity", "--episodes", 2)
    assert (out["normalized"], out["return_mean"]) == (last["normalized"], last["return_mean"])
    policy = dmc.load_policy(folder)
    raw = tar.observations[:64]
    assert isinstance(policy.obs_norm, ObsNormalizer)
    with_norm = policy(raw)
    policy.obs_norm = None
    assert not np.allclose(with_norm, policy(raw))  # the normaliser matters: it is not the identity here
    np.testing.assert_allclose(with_norm, policy(seen["norm"](raw)), rtol=1e-6, atol=1e-6)
    from safetensors.numpy import load_file

    from dmc.policy import Policy

    bad = {**card, "obs_norm": {**card["obs_norm"], "std": [0.0] * 11}}
    with pytest.raises(DmcError, match="obs_norm is not a valid normaliser"):
        Policy(folder / POLICY_FILE, load_file(str(folder / POLICY_FILE)), bad, "final")


def test_the_eval_noise_report_reproduces_the_record_then_evaluates_longer(done, tmp_path):
    """bench/eval_noise_report.py: the record's episodes give the record back; more give a standard error."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import eval_noise_report

    rec, folder, _ = done
    out = tmp_path / "noise.json"
    assert eval_noise_report.main([str(folder), "--episodes", "5", "--out", str(out)]) == 0
    row = json.loads(out.read_text())["rows"][0]
    assert row["record"] == rec["curve"][-1]["normalized"] and row["reproduces_record"]
    assert row["again"]["episodes"] == rec["budgets"]["eval_episodes"] and row["many"]["episodes"] == 5
    five = dmc.policy.evaluate(folder, episodes=5)
    assert row["many"]["se"] == pytest.approx(five["normalized_std"] / 5 ** 0.5)
    assert row["many"]["length_mean"] == five["length_mean"]
    best = eval_noise_report.report(folder, 5, best=True)
    assert best["record"] == rec["normalized_score"]["best"] and best["reproduces_record"]


def test_a_final_evaluation_scores_the_final_and_best_policy_with_more_episodes(random_policy_files, profile,
                                                                                tmp_path, capsys):
    """final_eval_episodes: the record's last and best again over many episodes, with a standard error;
    evaluation only, so it neither renames the profile nor stops a run folder from resuming."""
    longer = get_run_profile(profile, final_eval_episodes=4)
    assert longer.name == profile.name  # not part of the name: the same run's records
    first = _run(random_policy_files, profile, tmp_path)
    folder = tmp_path / f"hopper-gravity-m-m-iql-{profile.name}-s0"
    assert "final_evaluation" not in first
    (folder / "result.json").unlink()  # as if cut after its last checkpoint: the rerun resumes it
    rec = _run(random_policy_files, longer, tmp_path)
    assert rec["resumed"]["at_step"] == 200 and rec["curve"] == first["curve"]
    fe = rec["final_evaluation"]
    final = dmc.policy.evaluate(folder, episodes=4)
    best = dmc.policy.evaluate(folder / BEST_FILE, episodes=4)
    assert fe["episodes"] == 4 and fe["final"]["step"] == 200 and fe["final"]["normalized"] == final["normalized"]
    assert fe["final"]["se"] == pytest.approx(final["normalized_std"] / 2)
    assert (fe["final"]["length_mean"], fe["final"]["falls"]) == (final["length_mean"], final["falls"])
    assert fe["best"]["normalized"] == best["normalized"] and fe["best"]["step"] in (100, 200)
    with pytest.raises(DmcError, match="final_eval_episodes"):
        get_run_profile(profile, final_eval_episodes=1)
    # the command line says it too (the finished folder again: no training, the record rewritten)
    sets = ["iql_steps=200", "eval_every=100", "eval_episodes=2", "hidden=32,32", "cvae_steps=30", "cvae_hidden=32",
            "final_eval_episodes=4"]
    capsys.readouterr()
    assert main(["run", "--task", "hopper-gravity-m-m", "--algo", "iql", "--profile", "demo", "--source",
                 str(random_policy_files / "source.hdf5"), "--target", str(random_policy_files / "target.hdf5"),
                 "--runs", str(tmp_path), "--quiet", *[x for kv in sets for x in ("--set", kv)]]) == 0
    assert f"over 4 episodes: final (step 200) {fe['final']['normalized']:.1f} ± {fe['final']['se']:.1f}" \
        in capsys.readouterr().out


def test_best_of_a_run_without_a_simulator_says_why_there_is_none(random_policy_files, tmp_path):
    from dmc.errors import DmcError
    from dmc.experiments import get_run_profile, run

    p = get_run_profile("demo", **TINY)
    run(None, "iql", p, seed=0, source=random_policy_files / "source.hdf5", target=random_policy_files / "target.hdf5",
        runs_dir=tmp_path, name="offline", quiet=True)
    with pytest.raises(DmcError, match="no simulator") as e:
        dmc.load_policy(tmp_path / "offline", best=True)
    assert "older dmc" not in str(e.value)
    assert dmc.load_policy(tmp_path / "offline").act_dim == 3
