"""``dmc sweep --plan``: a grid's core-hours from the stage times of existing records."""

from __future__ import annotations

import json

from dmc.cli import main
from dmc.experiments.costplan import format_plan, predict
from dmc.experiments.profiles import get_run_profile
from dmc.experiments.sweep import make_spec, plan


def _record(folder, task, algo, seed, diffusion_steps=None, extra=None, **stages):
    budgets = {"iql_steps": 60000}
    if diffusion_steps is not None:
        budgets.update(diffusion="cpu", diffusion_overrides={"train_steps": diffusion_steps})
    rec = {"task": task, "algo": algo, "seed": seed, "profile": "cpu", "budgets": budgets, "stage_seconds": stages,
           **(extra or {})}
    (folder / f"{task}-{algo}-s{seed}-{diffusion_steps}.json").write_text(json.dumps(rec))


def test_the_plan_counts_shared_work_once_and_skips_what_is_done(tmp_path):
    recs = tmp_path / "records"
    recs.mkdir()
    _record(recs, "hopper-gravity-m-m", "dmc", 0, datasets=300, scores=60, diffusion=600, prior=200, train=1000)
    _record(recs, "hopper-gravity-m-m", "dmc", 1, datasets=2, scores=60, diffusion=600, prior=200, train=1200)
    _record(recs, "hopper-kinematic-m-m", "iql", 0, datasets=1, train=500)
    spec = make_spec("test", tasks=["hopper-gravity-m-m", "hopper-kinematic-m-m"], algos=["dmc", "iql"],
                     seeds=[0, 1], out=str(tmp_path / "sweep"))
    jobs = plan(spec)
    cpu = get_run_profile("cpu")
    got = predict(jobs, cpu, [recs])
    by = {j["name"]: j["seconds"] for j in got["jobs"]}
    # the first job of the grid pays the robot's source (the largest datasets time, 300 s) once
    assert by["hopper-gravity-m-m-dmc-cpu-s0"] == 300 + 60 + 600 + 200 + 1100  # stages once per task...
    assert by["hopper-gravity-m-m-dmc-cpu-s1"] == 1100  # ...the second seed trains only (median 1100)
    assert by["hopper-kinematic-m-m-iql-cpu-s0"] == 500
    # dmc on hopper-kinematic has no record of its own: the same robot and algorithm's are used
    assert by["hopper-kinematic-m-m-dmc-cpu-s0"] == 60 + 600 + 200 + 1100
    assert abs(got["core_hours"] * 3600 - sum(by.values())) < 1e-6
    # stages per run: every seed pays its stages
    per_run = predict(jobs, get_run_profile("cpu", stages_per="run"), [recs])
    assert {j["name"]: j["seconds"] for j in per_run["jobs"]}["hopper-gravity-m-m-dmc-cpu-s1"] == 860 + 1100
    # a finished run costs nothing
    done = jobs[0].folder
    done.mkdir(parents=True)
    (done / "result.json").write_text("{}")
    again = {j["name"]: j for j in predict(jobs, cpu, [recs])["jobs"]}
    assert again[jobs[0].name]["done"] and again[jobs[0].name]["seconds"] == 0


def test_sweep_plan_prints_and_runs_nothing(tmp_path, capsys):
    recs = tmp_path / "records"
    recs.mkdir()
    _record(recs, "hopper-gravity-m-m", "iql", 0, datasets=10, train=3600)
    out = tmp_path / "sweep"
    assert main(["sweep", "--tasks", "hopper-gravity-m-m", "--algos", "iql", "--seeds", "0,1", "--out", str(out),
                 "--plan", "--plan-from", str(recs)]) == 0
    text = capsys.readouterr().out
    assert "2 runs to go" in text and "2.0 core-hours" in text
    assert not (out / "runs").exists()


def test_the_diffusion_stage_is_scaled_to_the_jobs_denoiser_steps_where_no_record_has_them(tmp_path):
    recs = tmp_path / "records"
    recs.mkdir()
    _record(recs, "hopper-gravity-m-m", "dmc", 0, diffusion_steps=10000, scores=60, diffusion=600, prior=200,
            train=1000)
    spec = make_spec("test", tasks=["hopper-gravity-m-m"], algos=["dmc"], seeds=[0], out=str(tmp_path / "sweep"))
    cpu = get_run_profile("cpu")  # its denoiser trains 30k steps
    (job,) = predict(plan(spec), cpu, [recs])["jobs"]
    assert job["seconds"] == 60 + 3 * 600 + 200 + 1000
    assert job["basis"].endswith("; diffusion scaled from 10000-step records to 30000")
    # a record of the job's own budget is used as it is, and the others are not mixed in
    _record(recs, "hopper-gravity-m-m", "dmc", 0, diffusion_steps=30000, scores=60, diffusion=1500, prior=200,
            train=1000)
    (job,) = predict(plan(spec), cpu, [recs])["jobs"]
    assert job["seconds"] == 60 + 1500 + 200 + 1000 and "scaled" not in job["basis"]


def test_cached_stages_do_not_price_the_making_and_estimators_set_the_kind(tmp_path):
    recs = tmp_path / "records"
    recs.mkdir()
    # seed 0 made the OT scores (3000 s); seeds 1 and 2 loaded them (under a second): the making costs 3000
    _record(recs, "hopper-gravity-m-m", "otdf", 0, datasets=1, scores=3000, prior=100, train=1800)
    _record(recs, "hopper-gravity-m-m", "otdf", 1, datasets=1, scores=0.4, prior=0.001, train=1700)
    _record(recs, "hopper-gravity-m-m", "otdf", 2, datasets=1, scores=0.5, prior=0.002, train=1900)
    # a cheap classifier estimator on walker2d: not the kind of an optimal transport
    _record(recs, "walker2d-gravity-m-m", "dara", 0, datasets=1, scores=30, train=600)
    spec = make_spec("test", tasks=["hopper-kinematic-m-m", "walker2d-gravity-m-m"], algos=["otdf"], seeds=[0, 1],
                     out=str(tmp_path / "sweep"))
    got = predict(plan(spec), get_run_profile("cpu"), [recs])
    by = {j["name"]: j for j in got["jobs"]}
    assert by["hopper-kinematic-m-m-otdf-cpu-s0"]["seconds"] == 1 + 3000 + 100 + 1800
    assert by["hopper-kinematic-m-m-otdf-cpu-s1"]["seconds"] == 1800
    # walker2d has no transport record: otdf on other robots prices it, not DARA's classifier
    assert by["walker2d-gravity-m-m-otdf-cpu-s0"]["basis"].startswith("same algorithm, other robots")
    assert by["walker2d-gravity-m-m-otdf-cpu-s0"]["seconds"] == 1 + 3000 + 100 + 1800


def _stage(root, stage, key, estimator, info=True, **inputs):
    (root / stage / key).mkdir(parents=True)
    marker = {"stage": stage, "config": {"estimator": estimator} if estimator else {}, "inputs": inputs}
    if info:
        marker["info"] = {}
    (root / stage / key / "stage.json").write_text(json.dumps(marker))


def test_what_the_stage_cache_holds_is_free_and_the_empty_cache_total_is_beside(tmp_path):
    recs, cache = tmp_path / "records", tmp_path / "stages"
    recs.mkdir()
    source = tmp_path / "hopper-source.hdf5"
    source.write_bytes(b"x")
    ran = {"algo_fields": {"estimator": "transport", "diffusion": False},
           "inputs": {"source": "aa", "target": "bb", "scores": "cc"}, "source_file": str(source)}
    _record(recs, "hopper-gravity-m-m", "otdf", 0, extra=ran, datasets=300, scores=3000, prior=100, train=1800)
    spec = make_spec("test", tasks=["hopper-gravity-m-m"], algos=["otdf"], seeds=[1, 2], out=str(tmp_path / "sweep"))
    cpu = get_run_profile("cpu")

    def seconds(**kw):
        return {j["name"]: j["seconds"] for j in predict(plan(spec), cpu, [recs], **kw)["jobs"]}

    # an empty cache: the first seed to go makes the OT scores; the source file is here, so no source
    assert seconds(cache_root=cache)["hopper-gravity-m-m-otdf-cpu-s1"] == 3000 + 100 + 1800
    # scores of another estimator on the same pair are not the transport's
    _stage(cache, "scores", "k1", "knn", source="aa", target="bb")
    assert seconds(cache_root=cache)["hopper-gravity-m-m-otdf-cpu-s1"] == 3000 + 100 + 1800
    # a marker without `info` is not a finished stage (verify_stage refuses it): the run would remake it
    _stage(cache, "scores", "k0", "transport", info=False, source="aa", target="bb")
    assert seconds(cache_root=cache)["hopper-gravity-m-m-otdf-cpu-s1"] == 3000 + 100 + 1800
    _stage(cache, "scores", "k2", "transport", source="aa", target="bb")
    got = predict(plan(spec), cpu, [recs], cache_root=cache)
    assert [j["seconds"] for j in got["jobs"]] == [1800, 1800]
    assert [j["seconds_uncached"] for j in got["jobs"]] == [300 + 3000 + 100 + 1800, 1800]
    assert "with an empty cache 1.9 core-hours" in format_plan(got)
    source.unlink()  # the source file gone: the robot's source is made again
    assert seconds(cache_root=cache)["hopper-gravity-m-m-otdf-cpu-s1"] == 300 + 1800
