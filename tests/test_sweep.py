"""`dmc sweep`: the grid, resume, retries and failure isolation, on the local backend and on Ray."""

import json
import os
import sys
from pathlib import Path

import pytest

from dmc.cli import main
from dmc.errors import DmcError
from dmc.experiments.sweep import load_config, make_spec, run_sweep
from sweep_runners import fake_run as FAKE  # a Python argument (run_sweep(..., runner=)), never a YAML key
TESTS = str(Path(__file__).parent)


def lines(out: Path) -> list[dict]:
    return [json.loads(ln) for ln in (out / "results.jsonl").read_text().splitlines()]


def test_local_sweep_runs_the_grid_retries_once_and_survives_failures(tmp_path):
    spec = make_spec(tasks="t-a", algos=["ok", "flaky", "boom", "crash"], seeds="0,1", out=str(tmp_path),
                     profile="demo", workers=2)
    summary = run_sweep(spec, quiet=True, runner=FAKE)
    assert summary["total"] == 8 and summary["skipped"] == 0
    assert summary["finished"] == 4  # ok and flaky (after its retry), 2 seeds each
    failed = {f["name"]: f for f in summary["failed"]}
    assert len(failed) == 4 and all(f["attempts"] == 2 for f in failed.values())
    assert "RuntimeError: boom in t-a-boom-demo-s0" == failed["t-a-boom-demo-s0"]["error"]
    assert "exited with code 9" in failed["t-a-crash-demo-s1"]["error"]
    recs = lines(tmp_path)
    ok = {r["run"]: r for r in recs if r.get("status") != "failed"}
    assert ok["t-a-ok-demo-s1"]["normalized_score"]["last"] == 10.0 + 3  # this job's own record
    assert ok["t-a-flaky-demo-s0"]["attempts"] == 2
    assert (tmp_path / "runs" / "t-a-flaky-demo-s0" / "attempts").read_text() == "2"
    # each run had its own process, pinned to one thread
    assert len({r["pid"] for r in ok.values()}) == 4
    assert all("intra_op_parallelism_threads=1" in r["xla_flags"] for r in ok.values())
    # ... each on one core of its own while two ran at once, with half of an accelerator's memory each
    import os

    if hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2:
        assert all(len(r["affinity"]) == 1 for r in ok.values())
        assert {r["affinity"][0] for r in ok.values()} <= set(sorted(os.sched_getaffinity(0))[:2])
    if not {"XLA_PYTHON_CLIENT_MEM_FRACTION", "XLA_PYTHON_CLIENT_PREALLOCATE"} & set(os.environ):
        assert all(r["mem_fraction"] == "0.450" for r in ok.values())
    assert (tmp_path / "runs" / "t-a-boom-demo-s0" / "error.txt").read_text().count("boom") >= 1

    # rerun: the finished runs are skipped, only the failed ones are tried again
    again = run_sweep(spec, quiet=True, runner=FAKE)
    assert again["skipped"] == 4 and again["finished"] == 0 and len(again["failed"]) == 4
    assert (tmp_path / "runs" / "t-a-ok-demo-s0" / "attempts").read_text() == "1"


def test_a_finished_run_missing_from_the_jsonl_is_logged_on_resume(tmp_path):
    spec = make_spec(tasks=["t"], algos=["ok"], seeds=[0, 1], out=str(tmp_path), profile="demo")
    run_sweep(spec, quiet=True, runner=FAKE)
    first = (tmp_path / "results.jsonl").read_text().splitlines()
    (tmp_path / "results.jsonl").write_text(first[0] + "\n" + first[1][:20])  # killed mid-line
    summary = run_sweep(spec, quiet=True, runner=FAKE)
    assert summary["skipped"] == 2
    names = [r["run"] for r in map(json.loads, (tmp_path / "results.jsonl").read_text().splitlines()[2:])]
    missing = json.loads(first[1])["run"]
    assert names == [missing]


def test_yaml_config_and_flags(tmp_path):
    cfg = tmp_path / "s.yaml"
    cfg.write_text("tasks: [hopper-gravity-m-m]\nalgos: dmc,iql\nseeds: [0, 1, 2]\nprofile: cpu\n"
                   "set: {iql_steps: 20000}\nworkers: 1\n")
    spec = load_config(cfg, out=str(tmp_path / "o"))
    assert spec.algos == ("dmc", "iql") and spec.seeds == (0, 1, 2) and spec.overrides == ("iql_steps=20000",)
    assert spec.out == str(tmp_path / "o") and spec.workers == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("tasks: [hopper-gravity-m-m]\nalgos: [dmc]\nsedes: [0]\n")
    with pytest.raises(DmcError, match=r"bad.yaml.*sedes"):
        load_config(bad)
    with pytest.raises(DmcError, match="unknown algorithm|dmx"):
        run_sweep(make_spec(tasks="hopper-gravity-m-m", algos="dmx", out=str(tmp_path / "x")), quiet=True)
    with pytest.raises(DmcError, match="backend"):
        make_spec(tasks="a", algos="b", backend="slurm")
    assert main(["sweep", "--tasks", "hopper-gravity-m-m", "--algos", "iql", "--set", "iql_stepz=1",
                 "--out", str(tmp_path / "y")]) == 2


def test_given_datasets_reach_their_tasks_runs(tmp_path):
    (tmp_path / "t.hdf5").write_bytes(b"")
    cfg = tmp_path / "s.yaml"
    cfg.write_text("tasks: [a, b]\nalgos: [ok]\nprofile: demo\ndata: {a: {target: t.hdf5}}\n")
    spec = load_config(cfg, out=str(tmp_path / "o"))
    assert spec.data == (("a", "target", str(tmp_path / "t.hdf5")),)  # relative to the config's folder
    run_sweep(spec, quiet=True, runner=FAKE)
    given = {r["run"]: r["given"] for r in lines(tmp_path / "o")}
    assert given == {"a-ok-demo-s0": [None, str(tmp_path / "t.hdf5")], "b-ok-demo-s0": [None, None]}
    missing = make_spec(tasks="a", algos="ok", out=str(tmp_path / "m"), data={"a": {"target": "no.h5"}})
    with pytest.raises(DmcError, match="a target file no.h5 does not exist"):
        run_sweep(missing, quiet=True, runner=FAKE)
    with pytest.raises(DmcError, match="data.a must map"):
        make_spec(tasks="a", algos="ok", data={"a": {"targets": "x"}})


def test_ray_backend_runs_and_retries(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([TESTS, os.environ.get("PYTHONPATH", "")]))
    spec = make_spec(tasks="t", algos="ok,flaky,boom", seeds="0", out=str(tmp_path), backend="ray", workers=2,
                     profile="demo")
    try:
        summary = run_sweep(spec, quiet=True, runner=FAKE)
    finally:
        ray.shutdown()
    assert summary["finished"] == 2 and [f["name"] for f in summary["failed"]] == ["t-boom-demo-s0"]
    assert "boom in t-boom-demo-s0" in summary["failed"][0]["error"]
    assert (tmp_path / "runs" / "t-flaky-demo-s0" / "attempts").read_text() == "2"
    assert {r["run"] for r in lines(tmp_path) if r.get("status") != "failed"} == {"t-ok-demo-s0", "t-flaky-demo-s0"}


def test_a_real_tiny_sweep_end_to_end(tmp_path, capsys):
    """The real pipeline in a worker process: datasets made, trained, evaluated, logged to TensorBoard."""
    sets = ["source_size=3000", "target_episodes=2", "iql_steps=200", "eval_every=100", "eval_episodes=1",
            "hidden=32,32", "cvae_steps=20", "cvae_hidden=32"]
    args = ["sweep", "--tasks", "hopper-gravity-m-m", "--algos", "iql", "--seeds", "0", "--profile", "demo",
            "--out", str(tmp_path), "--publish", str(tmp_path / "pub"), "--quiet"] + [x for s in sets for x in ("--set", s)]
    from dmc.experiments.profiles import get_run_profile, parse_run_overrides

    profile = get_run_profile("demo", **parse_run_overrides(sets, "demo")).name  # "demo+<hash of the --set>"
    run_dir = tmp_path / "runs" / f"hopper-gravity-m-m-iql-{profile}-s0"
    assert main(args) == 0, (run_dir / "log.txt").read_text()[-2000:]
    rec = json.loads((run_dir / "result.json").read_text())
    assert rec["budgets"]["iql_steps"] == 200 and len(rec["curve"]) == 2 and rec["profile"] == profile
    assert lines(tmp_path)[0]["normalized_score"] == rec["normalized_score"]
    assert not (tmp_path / "pub" / "demo").exists()  # other budgets never land among the profile's own records
    published = json.loads((tmp_path / "pub" / profile / f"hopper-gravity-m-m-iql-{profile}-s0.json").read_text())
    assert published["normalized_score"] == rec["normalized_score"]
    from tensorboard_reader import scalars

    tb = scalars(run_dir / "tb")  # every evaluation is a TensorBoard scalar
    assert [s for s, _ in tb["eval/normalized"]] == [100, 200]
    assert [v for _, v in tb["eval/normalized"]] == pytest.approx([r["normalized"] for r in rec["curve"]])
    capsys.readouterr()
    assert main(args[:-len(sets) * 2] + [x for s in sets for x in ("--set", s)]) == 0  # all done: skipped
    assert len(lines(tmp_path)) == 1


def test_worker_slots_get_their_own_cores_and_an_equal_memory_share(monkeypatch):
    from dmc.experiments.sweep import gpu_memory_share, slot_cores

    assert slot_cores(0, 1, [0, 1]) == [0] and slot_cores(1, 1, [0, 1]) == [1]
    assert slot_cores(1, 2, [4, 5, 6, 7]) == [6, 7]
    assert slot_cores(2, 1, [0, 1]) is None  # more slots than cores: the OS schedules
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_PREALLOCATE", raising=False)
    assert gpu_memory_share(4) == {"XLA_PYTHON_CLIENT_MEM_FRACTION": "0.225"}
    assert gpu_memory_share(1) == {}  # one worker keeps JAX's default
    monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    assert gpu_memory_share(4) == {}  # the user's setting wins


def test_target_dir_reaches_every_run_and_a_missing_folder_is_refused(tmp_path):
    spec = make_spec(tasks="t-a", algos=["ok"], seeds="0", out=str(tmp_path / "s"), profile="demo", workers=1,
                     target_dir=str(tmp_path))
    run_sweep(spec, quiet=True, runner=FAKE)
    (rec,) = [r for r in lines(tmp_path / "s") if r.get("status") != "failed"]
    assert rec["target_dir"] == str(tmp_path)
    with pytest.raises(DmcError, match="target_dir .* is not a folder"):
        make_spec(tasks="t-a", algos=["ok"], target_dir=str(tmp_path / "nope"))


def test_log_every_reaches_every_run_only_where_it_is_set(tmp_path):
    for given, got in ((None, None), (250, 250)):
        out = tmp_path / f"s{given}"
        spec = make_spec(tasks="t-a", algos=["ok"], seeds="0", out=str(out), profile="demo", workers=1,
                         **({} if given is None else {"log_every": given}))
        run_sweep(spec, quiet=True, runner=FAKE)
        (rec,) = [r for r in lines(out) if r.get("status") != "failed"]
        assert rec["log_every"] == got  # unset: the runner's own default, so a custom runner need not take it
    for bad in (0, -5, 2.5, "10", True):
        with pytest.raises(DmcError, match="log_every must be a whole number"):
            make_spec(tasks="t-a", algos=["ok"], log_every=bad)


def test_the_grid_runs_seed_major_so_no_worker_waits_on_a_shared_stage(tmp_path):
    from dmc.experiments.sweep import make_spec, plan

    spec = make_spec("test", tasks=["hopper-gravity-m-m", "hopper-kinematic-m-m"], algos=["dmc", "iql"],
                     seeds=[0, 1], out=str(tmp_path / "s"))
    order = [(j.seed, j.task, j.algo) for j in plan(spec)]
    assert order == sorted(order, key=lambda x: x[0]) and [o[0] for o in order] == [0, 0, 0, 0, 1, 1, 1, 1]


def test_a_second_sweep_on_the_same_folder_is_refused_and_the_first_keeps_its_log(tmp_path, capsys):
    """Two sweeps on one --out used to log a finished run as failed, or twice: the folder is locked."""
    import subprocess
    import time

    spec = make_spec(tasks=["t"], algos=["ok"], seeds=[0], out=str(tmp_path), profile="demo")
    run_sweep(spec, quiet=True, runner=FAKE)
    before = (tmp_path / "results.jsonl").read_text()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from dmc.paths import folder_lock\n"
                               "with folder_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(60)",
                               str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(DmcError, match=rf"--out {tmp_path}: another dmc sweep is running on this folder "
                                           rf"\(pid {holder.pid}\)"):
            run_sweep(spec, quiet=True, runner=FAKE)
        assert main(["sweep", "--tasks", "hopper-gravity-m-m", "--algos", "iql", "--seeds", "0", "--profile",
                     "demo", "--out", str(tmp_path), "--quiet"]) == 2
        assert "another dmc sweep is running" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
    assert (tmp_path / "results.jsonl").read_text() == before
    t0 = time.time()
    assert run_sweep(spec, quiet=True, runner=FAKE)["skipped"] == 1  # the kernel dropped the dead holder's lock
    assert time.time() - t0 < 30


def test_a_published_record_counts_as_done_on_a_machine_without_the_run_folders(tmp_path):
    """A campaign resumes from its committed records: a job whose record is in publish/<profile>/ is
    skipped (and logged), the plan costs it nothing, and a record of another job under its name is refused."""
    from dmc.experiments.costplan import predict
    from dmc.experiments.profiles import get_run_profile
    from dmc.experiments.sweep import plan

    publish = tmp_path / "published"
    spec = make_spec(tasks=["t"], algos=["ok"], seeds=[0, 1], out=str(tmp_path / "sweep"), profile="demo",
                     publish=str(publish))
    jobs = plan(spec, FAKE)
    (publish / "demo").mkdir(parents=True)
    rec = {"task": "t", "algo": "ok", "seed": 0, "profile": "demo", "normalized_score": {"last": 1.0, "best": 2.0}}
    (publish / "demo" / f"{jobs[0].name}.json").write_text(json.dumps(rec))
    costs = predict(jobs, get_run_profile("demo"), [])
    assert [r["done"] for r in costs["jobs"]] == [True, False]
    summary = run_sweep(spec, quiet=True, runner=FAKE)
    assert summary["skipped"] == 1 and summary["finished"] == 1
    assert not (tmp_path / "sweep" / "runs" / jobs[0].name).exists()  # never run here
    logged = {r["run"]: r for r in lines(tmp_path / "sweep")}
    assert logged[jobs[0].name]["normalized_score"] == rec["normalized_score"]
    (publish / "demo" / f"{jobs[1].name}.json").write_text(json.dumps({**rec, "seed": 7}))
    spec2 = make_spec(tasks=["t"], algos=["ok"], seeds=[1], out=str(tmp_path / "other"), profile="demo",
                      publish=str(publish))
    with pytest.raises(DmcError, match=r"is not this job's"):
        run_sweep(spec2, quiet=True, runner=FAKE)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_workers_die_with_their_sweep(tmp_path, sig):
    """A sweep killed by a signal used to leave its workers training, unlogged, beside a rerun."""
    import signal
    import subprocess
    import time

    code = ("import sys; sys.path.insert(0, sys.argv[2]); from sweep_runners import fake_run\n"
            "from dmc.experiments.sweep import make_spec, run_sweep\n"
            "run_sweep(make_spec(tasks=['t'], algos=['sleep'], seeds=[0], out=sys.argv[1], profile='demo'),"
            " quiet=True, runner=fake_run)")
    sweep = subprocess.Popen([sys.executable, "-c", code, str(tmp_path), TESTS])
    runs = tmp_path / "runs"
    deadline = time.time() + 120
    while time.time() < deadline and not [p for p in runs.glob("*/pid") if p.read_text().strip()]:
        time.sleep(0.2)  # until the worker has written its whole pid
    (worker_pid,) = [int(p.read_text()) for p in runs.glob("*/pid")]
    sweep.send_signal(getattr(signal, sig))
    sweep.wait(timeout=30)

    def alive(pid: int) -> bool:  # a zombie (dead, not yet reaped by init) counts as gone
        try:
            return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
        except FileNotFoundError:
            return False

    deadline = time.time() + 20
    while time.time() < deadline and alive(worker_pid):
        time.sleep(0.2)
    if alive(worker_pid):
        os.kill(worker_pid, signal.SIGKILL)
        pytest.fail(f"worker {worker_pid} outlived its sweep ({sig})")


def test_a_sweep_file_s_also_grids_run_beside_it_and_flags_take_a_slice_of_all_of_them(tmp_path):
    from dmc.experiments.sweep import plan

    cfg = tmp_path / "c.yaml"
    cfg.write_text("tasks: [hopper-gravity-m-m, hopper-gravity-m-e]\nalgos: [dmc, iql]\nseeds: [0, 1]\n"
                   "also:\n  - {tasks: [hopper-gravity-m-m], algos: [otdf]}\n"
                   "  - {tasks: [hopper-gravity-m-m], algos: [dara], seeds: [0]}\n")
    names = lambda **kw: [j.name for j in plan(load_config(cfg, out=str(tmp_path / "o"), **kw))]
    every = names()
    assert len(every) == 2 * 2 * 2 + 2 + 1  # the main grid, otdf on the sweep's seeds, dara on seed 0
    assert every[:6] == ["hopper-gravity-m-m-dmc-cpu-s0", "hopper-gravity-m-m-iql-cpu-s0", "hopper-gravity-m-m-otdf-cpu-s0",
                         "hopper-gravity-m-m-dara-cpu-s0", "hopper-gravity-m-e-dmc-cpu-s0", "hopper-gravity-m-e-iql-cpu-s0"]
    assert [n[-2:] for n in every] == ["s0"] * 6 + ["s1"] * 5  # still seed-major
    # the flags slice every grid: otdf is only in the also grid, m-e only in the main one
    assert names(algos="otdf") == ["hopper-gravity-m-m-otdf-cpu-s0", "hopper-gravity-m-m-otdf-cpu-s1"]
    assert names(algos="dara,iql", seeds="0") == ["hopper-gravity-m-m-iql-cpu-s0", "hopper-gravity-m-m-dara-cpu-s0",
                                                  "hopper-gravity-m-e-iql-cpu-s0"]
    assert names(tasks="hopper-gravity-m-e", seeds="1") == ["hopper-gravity-m-e-dmc-cpu-s1", "hopper-gravity-m-e-iql-cpu-s1"]
    with pytest.raises(DmcError, match=r"--algos igdf: not in the grids of .*c.yaml"):
        names(algos="igdf")
    with pytest.raises(DmcError, match="selects no run"):
        names(tasks="hopper-gravity-m-e", algos="otdf")
    bad = tmp_path / "bad.yaml"
    bad.write_text("tasks: [hopper-gravity-m-m]\nalgos: [iql]\nalso:\n  - {tasks: [hopper-gravity-m-m], algo: [dara]}\n")
    with pytest.raises(DmcError, match=r"bad.yaml: also\[0\] must have 'tasks' and 'algos'"):
        load_config(bad)


def test_a_sweep_file_without_a_grid_key_takes_it_from_the_flags(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("algos: [iql]\nprofile: demo\n")
    spec = load_config(cfg, tasks="hopper-gravity-m-m", seeds="3")
    assert spec.tasks == ("hopper-gravity-m-m",) and spec.seeds == (3,) and spec.algos == ("iql",)


def test_the_campaign_file_holds_the_protocol_s_whole_grid(tmp_path):
    from dmc.experiments.sweep import plan

    root = Path(TESTS).parent
    jobs = plan(load_config(root / "configs" / "campaign.yaml", target_dir=str(tmp_path), out=str(tmp_path / "o")))
    cells = {(j.task, j.algo, j.seed) for j in jobs}
    mm = {t for t, _, _ in cells if t.endswith("-m-m")}
    assert len(mm) == 8 and len({t for t, _, _ in cells}) == 24
    assert {(t, "otdf", s) for t in mm for s in (0, 1, 2)} <= cells
    assert {(t, a, 0) for t in mm for a in ("dara", "bosa", "srpo", "igdf")} <= cells
    assert len(jobs) == 24 * 4 * 3 + 8 * 3 + 8 * 4
