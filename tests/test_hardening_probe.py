"""The probe of the second hardening pass: hostile files, outputs that name inputs, and faults of the environment,
one command each, run from an empty current folder. Each case must end as it is meant to -- a clean error (exit 2,
"dmc COMMAND: error: ..." and no traceback; "no run records" lists what it skipped below), a run that says what it
doubts (exit 0 with its warning) or a run that works (exit 0) -- and is counted otherwise as a traceback,
a silent-wrong result (exit 0 without the error or warning), a data loss (a file it reads, or wrote before,
changed) or unsafe (a file in the current folder, markup in a report).

The totals are printed with ``pytest -s``."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from dmc.cli import main
from dmc.data import write_hdf5
from helpers import tiny
from test_hardening import _flip_bit, exported, rec  # noqa: F401 -- exported is a fixture
from test_hardening_faults import full_disk, read_only

KINDS = ("clean", "warned", "ok", "traceback", "silent-wrong", "data loss", "unsafe")
MARKUP = ("<script>", "javascript:", "\\input{")


def _argv(*parts) -> list[str]:
    return [str(p) for p in parts]


def _cases(d: Path, policy: Path) -> list[dict]:
    """(label, argv, expected: "error" or the warning's words, patch(mp) before it runs, files it must keep)."""
    s, t, sweep = d / "S.hdf5", d / "T.hdf5", d / "sweep"
    make = ("data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "10")
    gap = ("gap", "--source", s, "--exact", "--no-figures", "--quiet")
    return [
        dict(label="gap --out the source", argv=_argv(*gap, "--target", t, "--out", s), keep=[s, t]),
        dict(label="report --markdown its records", argv=_argv("report", sweep, "--out", d / "rep", "--markdown",
                                                               sweep / "results.jsonl", "--quiet"), keep=[sweep]),
        dict(label="eval a changed policy", argv=_argv("eval", policy), before=lambda: _flip_bit(policy /
                                                                                                "policy.safetensors")),
        dict(label="sweep file of aliases", argv=_argv("sweep", d / "alias.yaml", "--out", d / "sw")),
        dict(label="sweep file with a key twice", argv=_argv("sweep", d / "twice.yaml", "--out", d / "sw")),
        dict(label="sweep seeds [0.5]", argv=_argv("sweep", d / "seeds.yaml", "--out", d / "sw")),
        dict(label="report of a FIFO", argv=_argv("report", d / "pipe.json", "--out", d / "rep2", "--quiet")),
        dict(label="report of markup names", argv=_argv("report", d / "markup", "--out", d / "rep3", "--quiet"),
             expected="skipped", markup=d / "rep3"),
        dict(label="DMC_HOME empty", argv=_argv(*make, "--out", d / "m.hdf5"),
             patch=lambda mp: mp.setenv("DMC_HOME", "")),
        dict(label="DMC_HOME a file", argv=_argv(*make, "--out", d / "m.hdf5"),
             patch=lambda mp: mp.setenv("DMC_HOME", str(s)), keep=[s]),
        dict(label="DMC_HOME read-only", argv=_argv(*make, "--out", d / "m.hdf5"),
             patch=lambda mp: (mp.setenv("DMC_HOME", str(d / "home")), read_only(mp, d / "home"))),
        dict(label="report folder read-only", argv=_argv("report", sweep, "--out", d / "ro", "--quiet"),
             patch=lambda mp: read_only(mp, d / "ro")),
        dict(label="full disk in data make", argv=_argv(*make, "--out", d / "made.hdf5"),
             patch=lambda mp: full_disk(mp, d), keep=[d / "made.hdf5"]),
        dict(label="full disk in report", argv=_argv("report", sweep, "--out", d / "old", "--quiet"),
             patch=lambda mp: full_disk(mp, d / "old"), keep=[d / "old"]),
        dict(label="report --out a file", argv=_argv("report", sweep, "--out", t, "--quiet"), keep=[t]),
        dict(label="gap with one file as source and target", argv=_argv(*gap, "--target", s, "--out", d / "g.npz"),
             expected="the same file as the source", keep=[s]),
        dict(label="data make of halfcheetah (MUJOCO_LOG.TXT)", argv=_argv("data", "make", "--domain",
             "halfcheetah-source", "--quality", "random", "--size", "10", "--out", d / "hc.hdf5"), expected="ok"),
        dict(label="report of a 300-character task", argv=_argv("report", d / "long.json", "--out", d / "rep5",
                                                                 "--quiet"), expected="ok"),
        dict(label="run --name too long for --publish", argv=_argv("run", "--task", "hopper-gravity-m-m", "--algo",
             "iql", "--source", s, "--target", t, "--runs", d / "runs", "--name", "r" * 251, "--publish", d / "pub")),
        dict(label="report of a curve run backwards", argv=_argv("report", d / "back.json", "--out", d / "rep4",
                                                                 "--quiet"), expected="is not after curve[0].step"),
    ]


@pytest.fixture
def probe_dir(tmp_path, exported):  # noqa: F811 -- the fixture of test_hardening
    d = tmp_path / "probe"
    d.mkdir()
    write_hdf5(tiny(200, seed=0), d / "S.hdf5")
    write_hdf5(tiny(100, seed=1), d / "T.hdf5")
    (d / "sweep").mkdir()
    (d / "sweep" / "results.jsonl").write_text(json.dumps(rec("iql")) + "\n")
    (d / "alias.yaml").write_text("t: &t [hopper-gravity-m-m]\ntasks: *t\nalgos: [iql]\n")
    (d / "twice.yaml").write_text("tasks: [hopper-gravity-m-m]\nalgos: [iql]\nalgos: [dmc]\n")
    (d / "seeds.yaml").write_text("tasks: [hopper-gravity-m-m]\nalgos: [iql]\nseeds: [0.5]\n")
    os.mkfifo(d / "pipe.json")
    (d / "markup").mkdir()
    (d / "markup" / "a.json").write_text(json.dumps(rec("<script>alert(1)</script>")))
    (d / "markup" / "b.json").write_text(json.dumps({**rec("iql"), "profile": "\\input{/etc/passwd}"}))
    (d / "markup" / "c.json").write_text(json.dumps(rec("iql")))
    backwards = {**rec("iql"), "curve": [{"step": 200, "normalized": 2.0}, {"step": 100, "normalized": 1.0}]}
    (d / "back.json").write_text(json.dumps(backwards))
    (d / "long.json").write_text(json.dumps({**rec("iql"), "task": "hopper-" + "x" * 293}))
    (d / "home").mkdir()
    (d / "old").mkdir()
    assert main(["report", str(d / "sweep"), "--out", str(d / "old"), "--quiet"]) == 0
    assert main(["data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "10", "--seed", "1",
                 "--out", str(d / "made.hdf5")]) == 0
    return d, exported


def _snapshot(paths) -> dict:
    files = [f for p in paths for f in ([p] if p.is_file() else sorted(p.rglob("*")))]
    return {f: f.read_bytes() for f in files if f.is_file() and not f.name.startswith(".")}


def _one(case: dict, cwd: Path, capsys) -> str:
    keep = _snapshot(case.get("keep", []))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("dmc.behavior.make.needs_child", lambda: False)  # the faults are made in this process
        mp.chdir(cwd)
        case.get("patch", lambda mp: None)(mp)
        case.get("before", lambda: None)()
        box: dict = {}

        def target():
            try:
                box["rc"] = main(case["argv"])
            except SystemExit as e:
                box["rc"] = e.code
            except Exception as e:  # noqa: BLE001 -- what the probe looks for
                box["error"] = e

        thread = threading.Thread(target=target, daemon=True)
        thread.start()
        thread.join(120)
    err = capsys.readouterr().err
    if thread.is_alive():
        return "traceback (still running after 120 s: a blocked read?)"
    if "error" in box:
        return f"traceback {type(box['error']).__name__}: {box['error']}"
    if _snapshot(case.get("keep", [])) != keep:
        return "data loss"
    written = _snapshot([case["markup"]]) if "markup" in case else {}
    if list(cwd.iterdir()) or any(m.encode() in text for text in written.values() for m in MARKUP):
        return "unsafe"
    expected, rc = case.get("expected", "error"), box["rc"]
    lines = err.strip().splitlines()
    if expected == "error":
        ok = rc == 2 and lines and lines[0].startswith("dmc ") and ": error: " in lines[0] and "Traceback" not in err
        return "clean" if ok else ("silent-wrong (exit 0)" if rc == 0 else f"unclean exit {rc}: {err[-200:]!r}")
    if expected == "ok":
        return "ok" if rc == 0 else f"unclean exit {rc}: {err[-200:]!r}"
    return "warned" if rc == 0 and expected in err else f"silent-wrong (exit {rc}, no {expected!r})"


def test_the_probe_of_faults_and_hostile_files_finds_no_traceback_loss_or_unsafe_result(probe_dir, tmp_path, capsys):
    d, policy = probe_dir
    outcome = {}
    for i, case in enumerate(_cases(d, policy)):
        cwd = tmp_path / "cwd" / str(i)  # each its own: a file one case leaves there is its own
        cwd.mkdir(parents=True)
        outcome[case["label"]] = _one(case, cwd, capsys)
    counts = {k: sum(v.startswith(k) for v in outcome.values()) for k in KINDS}
    with capsys.disabled():
        print(f"\nprobe: {len(outcome)} cases, {counts['clean']} clean errors, {counts['warned']} warned, "
              f"{counts['ok']} ok, "
              f"{counts['traceback']} tracebacks, {counts['silent-wrong']} silent-wrong, {counts['data loss']} data "
              f"loss, {counts['unsafe']} unsafe")
    bad = {k: v for k, v in outcome.items() if v not in ("clean", "warned", "ok")}
    assert not bad, json.dumps(bad, indent=1)
