"""The staged pipeline end to end on the bundled hopper policies, with tiny budgets."""

import json

import numpy as np
import pytest

from dmc.behavior.make import make_dataset
from dmc.behavior.rollout import random_policy
from dmc.cli import main
from dmc.domains import get_domain
from dmc.evaluate import evaluate_policy
from dmc.experiments import get_run_profile, run
from dmc.experiments.profiles import parse_run_overrides

TINY = dict(iql_steps=600, eval_every=300, eval_episodes=2, hidden=(64, 64), cvae_steps=50, cvae_hidden=32,
            diffusion_overrides={"train_steps": 100, "width": 64, "num_samples": 500, "steps_per_call": 50,
                                 "sample_steps": 4})


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    src, _ = make_dataset("hopper-source", "medium", size=4000, seed=0, out=d / "src.hdf5")
    tar, _ = make_dataset("hopper-gravity", "medium", episodes=3, seed=0, out=d / "tar.hdf5")
    return src, tar


def test_a_tiny_iql_run_beats_the_random_policy(files, tmp_path):
    src, tar = files
    # the default actor (a Gaussian log-likelihood with a state-dependent log-std in [-20, 2]) starts slower
    # than the MSE actor: 1.5 at 600 steps, 4.7 at 1200 (MSE: 7.4, 4.8), so this run takes 1200
    p = get_run_profile("demo", **{**TINY, "iql_steps": 1200, "eval_every": 600})
    rec = run("hopper-gravity-m-m", "iql", p, 0, source=src, target=tar, runs_dir=tmp_path, quiet=True)
    rand = evaluate_policy("hopper-gravity", lambda o: random_policy(3)(o, np.random.default_rng(0)), 5)
    # 1200 steps of IQL beat the random policy (4.7 vs 1.3 here; deterministic for a seed on CPU)
    assert rec["normalized_score"]["best"] > rand["normalized"] + 1.0, (rec["normalized_score"], rand)
    saved = json.loads((tmp_path / f"hopper-gravity-m-m-iql-{p.name}-s0" / "result.json").read_text())
    assert saved["normalized_score"] == rec["normalized_score"] and len(saved["curve"]) == 2
    # each evaluation row keeps the learner's diagnostics beside the scores (the report's DmC table reads them)
    assert all({"source_normalized", "actor_std", "omega_mean", "omega_kept", "synthetic_share_kept"} <= set(r)
               for r in saved["curve"])
    assert set(saved["stage_seconds"]) >= {"datasets", "scores", "prior", "train"}


def test_an_evaluation_counts_each_episodes_length_and_whether_it_fell():
    """Length and falls tell standing still from walking and falling at the same score (walker2d)."""
    from dmc.domains import make_env

    def push(o):  # full torque on every joint: the hopper throws itself over within a few dozen steps
        return np.ones((len(o), 3), np.float32)

    ev = evaluate_policy("hopper-gravity", push, 3, max_episode_steps=1000)
    lengths = []
    for i in range(3):  # the same episodes one at a time, by hand
        env, n, term = make_env("hopper-gravity"), 0, False
        env.reset(seed=100_000 + i)
        while not term and n < 1000:
            _, _, term, trunc, _ = env.step(np.ones(3, np.float32))
            n += 1
            term = term or trunc
        lengths.append(n)
        env.close()
    assert ev["falls"] == 3 and ev["length_mean"] == np.mean(lengths) and max(lengths) < 1000
    # cut by the time limit before it can fall: full length, no falls
    short = evaluate_policy("hopper-gravity", push, 2, max_episode_steps=3)
    assert (short["falls"], short["length_mean"]) == (0, 3.0)


def _tiny_dmc_args(src, tar, runs, *extra, eval_every: int) -> list[str]:
    """``dmc run`` arguments for a tiny DmC run of hopper-gravity-m-m on the given files."""
    sets = ["iql_steps=300", f"eval_every={eval_every}", "eval_episodes=1", "hidden=32,32", "cvae_steps=50",
            "cvae_hidden=32", "diffusion.train_steps=100", "diffusion.width=64", "diffusion.num_samples=500",
            "diffusion.steps_per_call=50", "diffusion.sample_steps=4"]
    return ["run", "--task", "hopper-gravity-m-m", "--algo", "dmc", "--profile", "demo", "--source", str(src),
            "--target", str(tar), "--runs", str(runs), "--json", *extra, *[x for kv in sets for x in ("--set", kv)]]


def test_dmc_runs_every_stage_and_caches_them(files, tmp_path, capsys):
    src, tar = files
    args = _tiny_dmc_args(src, tar, tmp_path, eval_every=300)
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"normalized_score", "stage_seconds"} <= set(out) and {"last", "best"} <= set(out["normalized_score"])
    assert {"scores", "diffusion", "prior", "train"} <= set(out["stage_seconds"])
    # a second run with another name reuses the cached scores, diffusion model and prior
    assert main(args + ["--name", "again"]) == 0
    again = json.loads(capsys.readouterr().out)
    for stage in ("scores", "diffusion", "prior"):
        assert again["stage_seconds"][stage] < max(0.5 * out["stage_seconds"][stage], 2.0), stage
    # the diffusion stage keeps its model for DiffusionModel.load: the same seed gives the stage's samples
    from dmc.data import load
    from dmc.diffusion.generate import DiffusionModel, generate
    from dmc.paths import dmc_home

    from dmc.paths import file_sha256

    stages = dmc_home() / "stages"
    stage = next(f.parent for f in (stages / "diffusion").glob("*/diffusion_model.msgpack")
                 if json.loads((f.parent / "stage.json").read_text())["config"]["overrides"]["width"] == 64)
    used = json.loads((stage / "stage.json").read_text())["inputs"]["scores"]
    scores = np.load(next(f for f in (stages / "scores").glob("*/scores.npy") if file_sha256(f) == used))
    model = DiffusionModel.load(stage / "diffusion_model.msgpack")
    synth, y = generate(model, scores, n=500, seed=0, quiet=True)
    kept = load(stage / "synthetic.hdf5")
    np.testing.assert_allclose(synth.observations, kept.observations, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(y, np.load(stage / "synthetic_scores.npy"))


def test_stages_per_task_shares_the_stages_and_changes_no_number_of_seed_0(files, tmp_path, capsys):
    """stages_per=task (the default): every seed of a task trains on seed 0's score file, synthetic set
    and prior, and its seed-0 record equals the per-run (stages_per=run) seed-0 record, stage for stage."""
    src, tar = files
    recs = {}
    for seed, per in ((0, "task"), (1, "task"), (0, "run")):
        assert main(_tiny_dmc_args(src, tar, tmp_path, "--seed", str(seed), "--set", f"stages_per={per}",
                                   eval_every=150)) == 0
        summary = json.loads(capsys.readouterr().out)
        folder = tmp_path / f"hopper-gravity-m-m-dmc-{summary['profile']}-s{seed}"
        assert summary["run_dir"] == str(folder)  # the --json summary says where the run's files are
        recs[seed, per] = json.loads((folder / "result.json").read_text())
    a, b, fresh = recs[0, "task"], recs[1, "task"], recs[0, "run"]
    assert a["inputs"] == b["inputs"] and a["score_histograms"] == b["score_histograms"]  # one stage set per task
    assert a["curve"] != b["curve"]  # the learner's own seed still differs
    assert fresh["profile"] != a["profile"] and fresh["inputs"] == a["inputs"]
    assert fresh["curve"] == a["curve"] and fresh["normalized_score"] == a["normalized_score"]


def test_seeds_vmapped_in_one_process_write_one_record_each(files, tmp_path, capsys):
    src, tar = files
    args = _tiny_dmc_args(src, tar, tmp_path, "--seeds", "0,1", "--publish", str(tmp_path / "pub"),
                          "--set", "stages_per=run", eval_every=150)
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["seed"] for r in out] == [0, 1]
    profile = out[0]["profile"]
    recs = [json.loads((tmp_path / f"hopper-gravity-m-m-dmc-{profile}-s{s}" / "result.json").read_text()) for s in (0, 1)]
    assert all(r["vmapped_seeds"] == [0, 1] and len(r["curve"]) == 2 for r in recs)
    assert all((tmp_path / "pub" / profile / f"hopper-gravity-m-m-dmc-{profile}-s{s}.json").exists() for s in (0, 1))
    # stages_per=run: each seed had its own diffusion samples (the stage is seeded), so the histograms of y differ
    assert recs[0]["score_histograms"]["synthetic"] != recs[1]["score_histograms"]["synthetic"]
    assert (tmp_path / f"hopper-gravity-m-m-dmc-{profile}-seeds0-1" / "checkpoint.msgpack").exists()
    # rerunning resumes from the finished shared checkpoint: same records, no training
    assert main(args) == 0
    again = json.loads(capsys.readouterr().out)
    assert [r["normalized_score"] for r in again] == [r["normalized_score"] for r in out]
    assert main([a if a != "0,1" else "0,x" for a in args]) == 2
    assert "--seeds: expected comma-separated integers" in capsys.readouterr().err


def test_overrides_that_change_budgets_rename_the_profile():
    base = get_run_profile("cpu")
    a = get_run_profile("cpu", iql_steps=30_000)
    assert base.name == "cpu" and a.name.startswith("cpu+") and len(a.name) == len("cpu+") + 6
    assert get_run_profile("cpu", iql_steps=30_000).name == a.name  # the same changes, the same name
    assert get_run_profile("cpu", iql_steps=20_000).name not in (a.name, "cpu")
    assert get_run_profile("cpu", iql_steps=base.iql_steps).name == "cpu"  # no change, no rename
    assert a.budgets()["iql_steps"] == 30_000


def test_run_overrides_parse_and_reject_bad_fields():
    o = parse_run_overrides(["iql_steps=10", "hidden=8,8", "diffusion.width=32"], "cpu")
    assert o["iql_steps"] == 10 and o["hidden"] == (8, 8) and o["diffusion_overrides"]["width"] == 32
    from dmc.errors import DmcError

    with pytest.raises(DmcError, match="--set 'nope=1'"):
        parse_run_overrides(["nope=1"])


def test_bundled_hopper_policies_order_expert_medium_random():
    rets = {}
    for q in ("random", "medium", "expert"):
        _, s = make_dataset("hopper-source", q, episodes=2, seed=0, out=None)
        rets[q] = s["returns"]["mean"]
    assert rets["expert"] > rets["medium"] > rets["random"], rets
    assert get_domain("hopper-source")


def test_iql_reward_scale_uses_complete_episodes_only():
    from dmc.agents.iql import iql_reward_scale
    from helpers import tiny

    a = tiny(20, rewards=np.ones(20))  # episodes: rows 0-10 (timeout) and 11-19 (terminal): returns 11, 9
    partial = tiny(6, rewards=np.full(6, 100.0), terminals=np.zeros(6), timeouts=np.zeros(6))  # cut by the file's end
    assert iql_reward_scale(a) == pytest.approx(1000.0 / 2.0)
    assert iql_reward_scale(a, partial) == pytest.approx(1000.0 / 2.0)  # its 600 is not an episode return
    with pytest.raises(ValueError, match="two complete episodes"):
        iql_reward_scale(partial)


def test_reward_scale_iql_reaches_the_learner_and_the_record(files, tmp_path, monkeypatch):
    import dmc.experiments.pipeline as pipeline
    from dmc.agents.iql import iql_reward_scale
    from dmc.data import load
    from dmc.errors import DmcError

    src, tar = files
    seen = {}
    real = pipeline.train_offline

    def spy(state, update, source, scores, target, *args, **kw):
        seen["src"], seen["tar"] = source.rewards.copy(), target.rewards.copy()
        return real(state, update, source, scores, target, *args, **kw)

    monkeypatch.setattr(pipeline, "train_offline", spy)
    p = get_run_profile("demo", **{**TINY, "iql_steps": 100, "eval_every": 100, "eval_episodes": 1},
                        reward_scale="iql")
    rec = run("hopper-gravity-m-m", "iql", p, 0, source=src, target=tar, runs_dir=tmp_path, quiet=True)
    s, t = load(src), load(tar)
    c = iql_reward_scale(s, t)
    assert rec["reward_scale"] == pytest.approx(c) and 0 < c < 1  # returns span more than 1000 here
    np.testing.assert_allclose(seen["src"], s.rewards * c, rtol=1e-6)
    np.testing.assert_allclose(seen["tar"], t.rewards * c, rtol=1e-6)
    with pytest.raises(DmcError, match="reward_scale"):
        get_run_profile("demo", reward_scale="max")


def test_data_with_no_simulator_trains_and_exports_without_evaluating(files, tmp_path, capsys):
    """``dmc run --source S --target T`` without --task: every stage runs, nothing is evaluated (said
    once), the record carries the offline diagnostics, and the policy is exported."""
    src, tar = files
    args = [a for a in _tiny_dmc_args(src, tar, tmp_path, eval_every=150) if a not in ("--task", "hopper-gravity-m-m")]
    assert main(args) == 0
    captured = capsys.readouterr()
    rec = json.loads(captured.out)
    assert captured.err.count("has no simulator, so nothing is evaluated") == 1
    assert rec["task"] == "data-src-tar" and rec["normalized_score"] is None
    assert {"scores", "diffusion", "prior", "train"} <= set(rec["stage_seconds"])
    folder = next(tmp_path.glob("data-src-tar-dmc-*-s0"))
    saved = json.loads((folder / "result.json").read_text())
    assert saved["evaluation"].startswith("none") and saved["physics"] is None
    assert [r["step"] for r in saved["curve"]] == [150, 300]
    assert all({"q_tar", "v_tar", "target_action_mse"} <= set(r) and "normalized" not in r for r in saved["curve"])
    card = json.loads((folder / "policy.json").read_text())
    assert card["evaluation"] is None and card["best"]["file"] is None and (folder / "policy.safetensors").exists()
    assert not (folder / "policy_best.safetensors").exists()
    import dmc

    assert dmc.load_policy(folder)(np.zeros(11)).shape == (3,)
    # widths the files do not have, and a --task with --obs-dim, are one clear error each
    assert main(args + ["--obs-dim", "17", "--name", "wide"]) == 2
    assert "observation width 11, expected 17 (--obs-dim)" in capsys.readouterr().err
    assert main(["run", "--task", "hopper-gravity-m-m", "--obs-dim", "11"]) == 2
    assert main(["run", "--source", str(src)]) == 2
    assert "--source and --target" in capsys.readouterr().err
