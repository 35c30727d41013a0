"""Hostile or mistaken inputs fail cleanly: an output never replaces an input, a changed policy file is
refused, a sweep file cannot bomb the parser or repeat a key, seeds are whole and >= 0, a record cannot
inject markup into a report, and a report or an eval never hangs on a FIFO or reads /dev/zero."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import dmc
from dmc.cli import main
from dmc.data import write_hdf5
from dmc.errors import DmcError
from dmc.experiments.report import load_records, write_report
from dmc.experiments.sweep import load_config, make_spec
from dmc.paths import file_sha256
from dmc.policy import BEST_FILE, CARD_FILE, FORMAT, POLICY_FILE, export_policy
from helpers import tiny

HOP = "hopper-gravity-m-m"


def _cli(capsys, *argv) -> tuple[int, str]:
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def _refused(rc: int, err: str, command: str, *words) -> None:
    """Exit 2 with one line that starts with the command and names each of ``words``."""
    assert rc == 2, err
    assert err.startswith(f"dmc {command}: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert str(w) in err, (w, err)


def _within(seconds: float, fn, *args):
    """``fn(*args)`` in a daemon thread: a read that blocks (a FIFO) fails the test instead of hanging it."""
    box = {}

    def target():
        try:
            box["value"] = fn(*args)
        except BaseException as e:  # noqa: BLE001 - handed back to the test
            box["error"] = e

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"{getattr(fn, '__name__', fn)} still running after {seconds} s (blocked on a read?)"
    if "error" in box:
        raise box["error"]
    return box["value"]


def _in_child(code: str, *args, timeout: float = 60) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter with 2 GiB of address space and a timeout: an unbounded read fails the
    test instead of hanging it or taking the machine's memory."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, preexec_fn=limit, env=env)


def _datasets(tmp_path: Path) -> tuple[Path, Path]:
    s, t = tmp_path / "S.hdf5", tmp_path / "T.hdf5"
    write_hdf5(tiny(200, seed=0), s)
    write_hdf5(tiny(100, seed=1), t)
    return s, t


def rec(algo: str, seed: int = 0, last: float = 10.0, **extra) -> dict:
    return {"task": HOP, "algo": algo, "seed": seed, "profile": "cpu", "physics": "mujoco210",
            "normalized_score": {"last": last, "best": last + 5},
            "curve": [{"step": 100, "normalized": 1.0}, {"step": 200, "normalized": 2.0}], **extra}


# ---- 1. an output never replaces an input -----------------------------------------------------------


GAP = ("--exact", "--no-figures", "--quiet")


def test_gap_refuses_an_out_that_is_one_of_its_inputs(tmp_path, capsys):
    s, t = _datasets(tmp_path)
    before = {p: p.read_bytes() for p in (s, t)}
    link, hard = tmp_path / "link.hdf5", tmp_path / "hard.hdf5"
    link.symlink_to(s)
    os.link(t, hard)
    for out, flag in ((s, "--source"), (t, "--target"), (link, "--source"), (hard, "--target")):
        rc, err = _cli(capsys, "gap", "--source", s, "--target", t, "--out", out, *GAP)
        _refused(rc, err, "gap", f"--out {out}", f"same file as {flag}", "never replaces an input")
    assert {p: p.read_bytes() for p in (s, t)} == before


def test_gap_replaces_an_existing_file_only_if_it_made_it_or_with_force(tmp_path, capsys):
    s, t = _datasets(tmp_path)
    other = tmp_path / "other.hdf5"  # a dataset, not a score file
    write_hdf5(tiny(50, seed=2), other)
    before = other.read_bytes()
    rc, err = _cli(capsys, "gap", "--source", s, "--target", t, "--out", other, *GAP)
    _refused(rc, err, "gap", f"--out {other}", "not a score file", "--force")
    assert other.read_bytes() == before
    assert _cli(capsys, "gap", "--source", s, "--target", t, "--out", other, "--force", *GAP)[0] == 0
    assert _cli(capsys, "gap", "--source", s, "--target", t, "--out", other, *GAP)[0] == 0  # its own score file


def test_report_refuses_to_write_over_its_records_or_its_intro(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    records = sweep / "results.jsonl"
    records.write_text(json.dumps(rec("iql")) + "\n" + json.dumps(rec("dmc", last=30.0)) + "\n")
    intro = tmp_path / "intro.md"
    intro.write_text("What the runs show.\n")
    before = records.read_bytes(), intro.read_bytes()
    out = tmp_path / "rep"
    rc, err = _cli(capsys, "report", sweep, "--out", out, "--markdown", records, "--quiet")
    _refused(rc, err, "report", f"--markdown {records}", "same file as", "never replaces an input")
    rc, err = _cli(capsys, "report", sweep, "--out", out, "--intro", intro, "--markdown", intro, "--quiet")
    _refused(rc, err, "report", f"--markdown {intro}", "same file as --intro")
    assert (records.read_bytes(), intro.read_bytes()) == before
    with pytest.raises(DmcError, match="never replaces an input"):
        write_report([records], out, markdown=records)


def test_report_replaces_a_markdown_file_only_if_it_made_it_or_with_force(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "results.jsonl").write_text(json.dumps(rec("iql")) + "\n")
    notes = tmp_path / "notes.md"
    notes.write_text("# My notes\n")
    rc, err = _cli(capsys, "report", sweep, "--out", tmp_path / "rep", "--markdown", notes, "--quiet")
    _refused(rc, err, "report", f"--markdown {notes}", "--force")
    assert notes.read_text() == "# My notes\n"
    assert _cli(capsys, "report", sweep, "--out", tmp_path / "rep", "--markdown", notes, "--quiet", "--force")[0] == 0
    assert notes.read_text().startswith("# dmc report")
    assert _cli(capsys, "report", sweep, "--out", tmp_path / "rep", "--markdown", notes, "--quiet")[0] == 0
    rc, err = _cli(capsys, "report", sweep, "--out", notes, "--quiet")  # a file where the report folder goes
    _refused(rc, err, "report", f"--out {notes}", "folder")


def test_diffuse_refuses_an_out_or_model_out_that_is_an_input_or_not_its_own(tmp_path, capsys):
    s, _ = _datasets(tmp_path)
    scores = tmp_path / "scores.npy"
    np.save(scores, np.linspace(0, 1, 200).astype(np.float32))
    before = s.read_bytes(), scores.read_bytes()
    small = ("--train-steps", "2", "--samples", "10", "--quiet")
    for flag, out, same in (("--out", s, "--source"), ("--out", scores, "--scores"), ("--model-out", s, "--source"),
                            ("--model-out", scores, "--scores")):
        rc, err = _cli(capsys, "diffuse", "--source", s, "--scores", scores, flag, out, *small)
        _refused(rc, err, "diffuse", f"{flag} {out}", f"same file as {same}")
    assert (s.read_bytes(), scores.read_bytes()) == before
    other = tmp_path / "other.hdf5"
    write_hdf5(tiny(50, seed=2), other)
    rc, err = _cli(capsys, "diffuse", "--source", s, "--scores", scores, "--out", other, *small)
    _refused(rc, err, "diffuse", f"--out {other}", "not a synthetic dataset", "--force")


def test_data_make_refuses_to_replace_a_file_it_did_not_make(tmp_path, capsys):
    published = tmp_path / "hopper_gravity_0.5_medium.hdf5"  # a dataset from elsewhere: no dmc metadata
    write_hdf5(tiny(50), published)
    notes = tmp_path / "notes.npz"
    notes.write_text("not an archive")
    for out in (published, notes):
        before = out.read_bytes()
        rc, err = _cli(capsys, "data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "10",
                       "--out", out)
        _refused(rc, err, "data", f"--out {out}", "not a dataset made by dmc data make", "--force")
        assert out.read_bytes() == before
    make = ("data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "10", "--out")
    assert _cli(capsys, *make, published, "--force")[0] == 0
    assert _cli(capsys, *make, published)[0] == 0  # now its own file: replaced without --force


def _params(rng) -> dict:
    layers = [(11, 32), (32, 6)]  # hopper: 11 observations, 3 actions (mean and log-std head)
    return {"params": {"MLP_0": {f"dense_{i}": {"kernel": (0.3 * rng.normal(size=shape)).astype(np.float32),
                                                  "bias": (0.1 * rng.normal(size=shape[1])).astype(np.float32)}
                                 for i, shape in enumerate(layers)}}}


@pytest.fixture
def exported(tmp_path):
    """A policy folder as a run exports it (final and best actor, card), without training one."""
    rng = np.random.default_rng(0)
    folder = tmp_path / "run"
    card = {"format": FORMAT, "task": HOP, "algo": "iql", "profile": "demo", "seed": 0,
            "evaluation": {"domain": "hopper-gravity", "episodes": 1, "seed": 100_000},
            "final": {"step": 2}, "best": {"step": 1}}
    export_policy(folder, _params(rng), card, best_params=_params(rng))
    return folder


def test_eval_video_refuses_to_replace_a_file_that_is_not_a_video(exported, tmp_path, capsys):
    notes = tmp_path / "notes.mp4"
    notes.write_text("my notes, not a video")
    rc, err = _cli(capsys, "eval", exported, "--video", notes)
    _refused(rc, err, "eval", f"--video {notes}", "not an mp4 video", "--force")
    assert notes.read_text() == "my notes, not a video"


# ---- 2. a policy file carries its checksum ----------------------------------------------------------


def _flip_bit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[-4] ^= 1  # the lowest mantissa bit of the last float: the tensors stay finite, the action changes
    path.write_bytes(bytes(data))


def test_the_card_carries_the_sha256_of_each_weights_file(exported):
    card = json.loads((exported / CARD_FILE).read_text())
    assert card["sha256"] == {POLICY_FILE: file_sha256(exported / POLICY_FILE),
                              BEST_FILE: file_sha256(exported / BEST_FILE)}
    assert dmc.load_policy(exported).card == card  # the loaded card is the file's, checksums and all


def test_a_changed_weights_file_is_refused_naming_the_file(exported, capsys):
    obs = np.linspace(-1, 1, 11, dtype=np.float32)
    best = dmc.load_policy(exported, best=True)(obs)
    _flip_bit(exported / POLICY_FILE)
    for path in (exported, exported / POLICY_FILE):
        with pytest.raises(DmcError, match=f"{exported / POLICY_FILE}: sha256 .* differs from .*{CARD_FILE}"):
            dmc.load_policy(path)
    np.testing.assert_array_equal(dmc.load_policy(exported, best=True)(obs), best)  # the best file is intact
    rc, err = _cli(capsys, "eval", exported)
    _refused(rc, err, "eval", exported / POLICY_FILE, "sha256")
    _flip_bit(exported / BEST_FILE)
    with pytest.raises(DmcError, match=f"{exported / BEST_FILE}: sha256"):
        dmc.load_policy(exported, best=True)


def test_a_policy_exported_before_checksums_still_loads_unchecked(exported):
    card = json.loads((exported / CARD_FILE).read_text())
    del card["sha256"]
    (exported / CARD_FILE).write_text(json.dumps(card, indent=2))
    obs = np.linspace(-1, 1, 11, dtype=np.float32)
    before = dmc.load_policy(exported)(obs)
    _flip_bit(exported / POLICY_FILE)
    assert dmc.load_policy(exported)(obs).shape == before.shape  # no checksum to check: it loads as before


def test_a_policy_or_card_that_is_a_fifo_or_dev_zero_is_refused_not_read(exported, tmp_path):
    fifo, zero = tmp_path / "fifo", tmp_path / "zero"
    fifo.mkdir()
    os.mkfifo(fifo / POLICY_FILE)
    zero.mkdir()
    (zero / POLICY_FILE).symlink_to("/dev/zero")
    (exported / CARD_FILE).unlink()
    os.mkfifo(exported / CARD_FILE)
    code = ("import json, sys\nimport dmc\nfrom dmc.errors import DmcError\nerrors = []\n"
            "for path in sys.argv[1:]:\n"
            "    try:\n        dmc.load_policy(path)\n        errors.append(None)\n"
            "    except DmcError as e:\n        errors.append(str(e))\n"
            "print(json.dumps(errors))")
    child = _in_child(code, fifo, zero, exported)  # a read that blocks or never ends fails here, in a child
    assert child.returncode == 0, child.stderr
    assert json.loads(child.stdout) == [f"{fifo / POLICY_FILE}: a named pipe (FIFO), not a regular file: not read",
                                        f"{zero / POLICY_FILE}: a character device, not a regular file: not read",
                                        f"{exported / CARD_FILE}: a named pipe (FIFO), not a regular file: not read"]


# ---- 3. and 4. sweep files: no aliases, no repeated keys, whole seeds >= 0 --------------------------


def _sweep_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "sweep.yaml"
    path.write_text(text)
    return path


def test_a_sweep_file_with_yaml_aliases_is_refused(tmp_path):
    alias = _sweep_file(tmp_path, f"t: &t [{HOP}]\ntasks: *t\nalgos: [iql]\n")
    with pytest.raises(DmcError, match=rf"{alias}.*line 1: .*anchors and aliases"):
        load_config(alias)
    levels = ["a: &a [x, x, x, x, x, x, x, x, x, x]"] + \
        [f"{c}: &{c} [{', '.join(['*' + p] * 10)}]" for p, c in zip("abcd", "bcde")]
    bomb = _sweep_file(tmp_path, "\n".join(levels) + "\ntasks: *e\nalgos: [iql]\n")  # billion laughs, 10^5 here
    with pytest.raises(DmcError, match="anchors and aliases"):
        _within(30, load_config, bomb)


def test_a_sweep_file_with_a_repeated_key_is_refused(tmp_path):
    top = _sweep_file(tmp_path, f"tasks: [{HOP}]\nalgos: [iql]\ntasks: [walker2d-kinematic-m-e]\n")
    with pytest.raises(DmcError, match=rf"{top}.*line 3: key 'tasks' appears twice"):
        load_config(top)
    nested = _sweep_file(tmp_path, f"tasks: [{HOP}]\nalgos: [iql]\nset:\n  iql_steps: 100\n  iql_steps: 200\n")
    with pytest.raises(DmcError, match="line 5: key 'iql_steps' appears twice"):
        load_config(nested)


def test_a_sweep_file_that_is_a_fifo_is_refused_not_read(tmp_path):
    os.mkfifo(tmp_path / "sweep.yaml")
    with pytest.raises(DmcError, match="a named pipe"):
        _within(30, load_config, tmp_path / "sweep.yaml")


@pytest.mark.parametrize("seeds, bad", [([0.5, 1.9], "0.5"), ([-1], "-1"), ([True, False], "True"), ("0,-2", "-2"),
                                        ("1.5", "1.5"), ([0, "x"], "x")])
def test_seeds_that_are_not_whole_and_non_negative_are_refused(seeds, bad, tmp_path):
    with pytest.raises(DmcError, match=rf"sweep.yaml: 'seeds' value '?{bad}'?: expected an integer >= 0"):
        make_spec("sweep.yaml", tasks=[HOP], algos=["iql"], seeds=seeds)
    cfg = _sweep_file(tmp_path, f"tasks: [{HOP}]\nalgos: [iql]\nseeds: {json.dumps(seeds)}\n")
    with pytest.raises(DmcError, match=rf"'seeds' value '?{bad}'?"):
        load_config(cfg)


def test_good_seeds_still_read():
    for seeds, want in (([0, 1, 2], (0, 1, 2)), ("0, 1", (0, 1)), (3, (3,)), (["4"], (4,))):
        assert make_spec("s", tasks=[HOP], algos=["iql"], seeds=seeds).seeds == want


# ---- 5. a record cannot inject markup into a report -------------------------------------------------


def test_records_whose_names_would_inject_markup_are_skipped_with_a_reason(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    bad = {"script.json": rec("<script>alert(1)</script>"),
           "link.json": {**rec("iql", 1), "task": "x](javascript:alert(1))"},
           "tex.json": {**rec("iql", 2), "profile": "\\input{/etc/passwd}"},
           "physics.json": {**rec("iql", 3), "physics": "x\\input{/etc/passwd}"},
           "seed.json": rec("iql", "<img src=x onerror=alert(1)>")}
    for name, r in {**bad, "good.json": rec("iql")}.items():
        (root / name).write_text(json.dumps(r))
    (root / "results.jsonl").write_text(json.dumps({"task": HOP, "algo": "<b>x</b>", "seed": 0, "profile": "cpu",
                                                    "status": "failed", "error": "boom"}) + "\n")
    (root / "est.json").write_text(json.dumps([{"domain": "<i>d</i>", "estimator": "knn", "spearman": 0.5,
                                                "auroc": 0.6}]))
    written = write_report([root], tmp_path / "rep", markdown=tmp_path / "RESULTS.md")
    reasons = {s["from"]: s["reason"] for s in written["skipped"]}
    assert reasons[str(root / "script.json")].startswith("algo is not a valid name: it contains ")
    assert reasons[str(root / "link.json")].startswith("task is not a valid name")
    assert reasons[str(root / "tex.json")].startswith("profile is not a valid name")
    assert reasons[str(root / "physics.json")].startswith("physics is not a valid name")
    assert reasons[str(root / "seed.json")].startswith("seed is not a valid name")
    assert reasons[f"{root / 'results.jsonl'}:1"].startswith("algo is not a valid name")
    assert reasons[str(root / "est.json")].startswith("rows[0]: domain is not a valid name")
    for key in ("md", "tex", "html", "csv", "markdown"):
        text = Path(written[key]).read_text()
        for needle in ("<script>", "javascript:alert", "\\input{", "<img src=x", "<b>x</b>", "<i>d</i>"):
            assert needle not in text, (key, needle)
    runs = load_records([root])[0]
    assert [(r["algo"], r["seed"]) for r in runs] == [("iql", 0)]


# ---- 6. bounded reads -------------------------------------------------------------------------------


def test_report_skips_fifos_devices_and_oversized_files_without_reading_them(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    (root / "good.json").write_text(json.dumps(rec("iql")))
    os.mkfifo(root / "pipe.json")
    (root / "zero.json").symlink_to("/dev/zero")
    with open(root / "big.json", "wb") as f:  # sparse: no disk used
        f.truncate(60 * 2**20)
    code = ("import json, sys\nfrom dmc.experiments.report import load_records\n"
            "runs, _, _, skipped = load_records(sys.argv[1])\n"
            "print(json.dumps({'runs': len(runs), 'skipped': skipped}))")
    child = _in_child(code, root)
    assert child.returncode == 0, child.stderr
    got = json.loads(child.stdout)
    reasons = {Path(s["from"]).name: s["reason"] for s in got["skipped"]}
    assert got["runs"] == 1
    assert reasons["pipe.json"].startswith("a named pipe (FIFO), not a regular file")
    assert reasons["zero.json"].startswith("a character device, not a regular file")
    assert reasons["big.json"].startswith(f"{60 * 2**20} bytes, over the limit of")


def test_report_intro_that_is_a_fifo_is_refused(tmp_path, capsys):
    (tmp_path / "r.json").write_text(json.dumps(rec("iql")))
    os.mkfifo(tmp_path / "intro.md")
    rc, err = _within(60, _cli, capsys, "report", tmp_path / "r.json", "--out", tmp_path / "rep", "--intro",
                      tmp_path / "intro.md", "--quiet")
    _refused(rc, err, "report", f"--intro {tmp_path / 'intro.md'}", "a named pipe")


def test_a_diverged_run_stops_with_the_loss_and_step_and_exports_nothing(random_policy_files, tmp_path):
    from dmc.experiments import get_run_profile, run

    p = get_run_profile("demo", iql_steps=200, eval_every=100, eval_episodes=1, hidden=(16, 16),
                        learner_overrides={"lr": 1e30})
    with pytest.raises(DmcError, match=r"training diverged: \w+_loss is (nan|inf|-inf) in the chunk ending at step 100"):
        run("hopper-gravity-m-m", "iql", p, seed=0, source=random_policy_files / "source.hdf5",
            target=random_policy_files / "target.hdf5", runs_dir=tmp_path, quiet=True)
    # nothing exported, no record: a failed first run leaves no folder behind (dmc.experiments.runfolder)
    assert not list(tmp_path.rglob("policy*.safetensors")) and not list(tmp_path.rglob("result.json"))


@pytest.mark.parametrize("item, field", [("diffusion.guidance=nan", "guidance"), ("diffusion.adam_b2=2", "adam_b2"),
                                         ("diffusion.weight_decay=-1", "weight_decay"),
                                         ("diffusion.grad_clip=nan", "grad_clip")])
def test_a_bad_diffusion_float_is_refused_before_any_work(item, field):
    from dmc.experiments.profiles import get_run_profile, parse_run_overrides

    with pytest.raises(DmcError, match=f"diffusion profile field {field}"):
        get_run_profile("cpu", **parse_run_overrides([item], "cpu"))


@pytest.mark.parametrize("item, what", [("learner.lr=inf", "learner.lr"), ("learner.polyak=2", "learner.polyak"),
                                        ("learner.adv_clip=-1", "learner.adv_clip"), ("prior_lambda=inf", "prior_lambda"),
                                        ("hidden=256.9", "hidden"), ("source_size=1e30", "source_size"),
                                        ("iql_steps=1e30", "iql_steps")])
def test_doubtful_learner_and_profile_values_are_refused_naming_the_field(item, what):
    from dmc.experiments.profiles import get_run_profile, parse_run_overrides

    with pytest.raises(DmcError, match=what):
        get_run_profile("cpu", **parse_run_overrides([item], "cpu"))


def test_report_validates_seeds_scores_and_their_order(tmp_path):
    from dmc.experiments.report import load_records

    def rec(name, seed, last, best):
        r = {"task": "hopper-gravity-m-m", "algo": "dmc", "seed": seed, "profile": "cpu", "physics": "mujoco210",
             "normalized_score": {"last": last, "best": best},
             "curve": [{"step": 100, "normalized": last, "return_mean": 0.0}]}
        (tmp_path / f"{name}.json").write_text(json.dumps(r))

    rec("a", 0, 1.0, 2.0)
    rec("b", "0", 1.0, 2.0)  # the same seed as a string: one run, not two
    rec("c", "abc", 1.0, 2.0)
    rec("d", 1, 1e308, 1e308)
    rec("e", 2, 5.0, 3.0)
    runs, _, _, skipped = load_records([tmp_path])
    assert len(runs) == 1
    reasons = " | ".join(s["reason"] for s in skipped)
    assert "seed is not a whole number" in reasons and "beyond any normalised return" in reasons
    assert "is below .last" in reasons and len(skipped) == 3
