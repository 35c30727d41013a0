"""Faults of the environment and doubtful data fail cleanly: a read-only or full folder, a bad ``DMC_HOME``, names
too long for a file name and a killed write's temp files give one line naming the path and the cause (exit 2) and
leave what was written intact; doubtful data and curves are said, naming the file."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dmc.cli import main
from dmc.data import write_hdf5
from dmc.data.validate import check_for_domain, check_pair
from dmc.experiments.report import load_records, write_report
from dmc.paths import NAME_MAX, STALE_AGE, TMP_SUFFIX, atomic_path, write_text_atomic
from helpers import tiny
from test_hardening import _cli, _refused

HOP = "hopper-gravity-m-m"
TINY_SETS = [x for kv in ("iql_steps=100", "eval_every=100", "eval_episodes=1", "hidden=16,16") for x in ("--set", kv)]
MAKE = ("data", "make", "--domain", "hopper-source", "--quality", "random", "--size", "10")


@pytest.fixture(autouse=True)
def _in_process(monkeypatch):
    """``data make`` here, not in a child on the reference kernels: the faults below are made in this process."""
    monkeypatch.setattr("dmc.behavior.make.needs_child", lambda: False)


def _inside(folder: str, path) -> bool:
    p = os.path.abspath(os.fsdecode(path))
    return p == folder or p.startswith(folder + os.sep)


def read_only(mp: pytest.MonkeyPatch, folder) -> None:
    """Creating a file or folder under ``folder`` fails with EROFS, as on a read-only mount (a test run as root
    would pass a chmod)."""
    real_mkdir, real_open = os.mkdir, os.open
    folder = os.path.abspath(folder)

    def mkdir(path, mode=0o777, **kw):
        if _inside(folder, path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))
        return real_mkdir(path, mode, **kw)

    def open_(path, flags, mode=0o777, **kw):
        if flags & (os.O_CREAT | os.O_WRONLY | os.O_RDWR) and _inside(folder, path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))
        return real_open(path, flags, mode, **kw)

    mp.setattr(os, "mkdir", mkdir)
    mp.setattr(os, "open", open_)


def full_disk(mp: pytest.MonkeyPatch, folder) -> None:
    """The fsync of every file written under ``folder`` fails with ENOSPC and no file name, as a full disk reports
    a write the kernel had buffered."""
    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc/self/fd to tell which file an fsync is for")
    real = os.fsync
    folder = os.path.realpath(folder)

    def fsync(fd):
        if _inside(folder, os.readlink(f"/proc/self/fd/{fd}")):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    mp.setattr(os, "fsync", fsync)


def _temps(folder: Path) -> list[Path]:
    return sorted(folder.rglob(f".*{TMP_SUFFIX}"))


def rec(algo: str = "iql", seed: int = 0, task: str = HOP, curve=None) -> dict:
    return {"task": task, "algo": algo, "seed": seed, "profile": "cpu", "physics": "mujoco210",
            "normalized_score": {"last": 10.0, "best": 15.0},
            "curve": curve or [{"step": 100, "normalized": 1.0}, {"step": 200, "normalized": 2.0}]}


def _run_argv(files: Path, runs: Path, *extra) -> list:
    return ["run", "--task", HOP, "--algo", "iql", "--profile", "demo", "--source", files / "source.hdf5",
            "--target", files / "target.hdf5", "--runs", runs, "--quiet", *TINY_SETS, *extra]


# ---- DMC_HOME ---------------------------------------------------------------------------------------


def test_an_empty_dmc_home_is_refused_and_writes_nothing_in_the_current_folder(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("DMC_HOME", "")
    monkeypatch.chdir(tmp_path)
    rc, err = _cli(capsys, *MAKE, "--out", tmp_path / "out" / "d.hdf5")
    _refused(rc, err, "data", "DMC_HOME is set but empty")
    assert list(tmp_path.iterdir()) == []  # no xml/ where the user stands


def test_a_dmc_home_that_is_a_file_is_refused_and_the_file_kept(monkeypatch, tmp_path, capsys):
    home = tmp_path / "home"
    home.write_text("my notes")
    monkeypatch.setenv("DMC_HOME", str(home))
    rc, err = _cli(capsys, *MAKE, "--out", tmp_path / "d.hdf5")
    _refused(rc, err, "data", f"DMC_HOME={home}", "not a folder")
    assert home.read_text() == "my notes"


def test_a_relative_dmc_home_is_taken_from_the_current_folder(monkeypatch, tmp_path):
    from dmc.domains import make_env

    monkeypatch.setenv("DMC_HOME", "cache")
    monkeypatch.chdir(tmp_path)
    make_env("hopper-gravity").close()  # its edited XML in the cache: Gymnasium needs an absolute path to it
    assert list((tmp_path / "cache" / "xml").glob("hopper-gravity-*.xml"))


# ---- read-only folders ------------------------------------------------------------------------------


def test_a_read_only_dmc_home_is_one_line_naming_the_folder(monkeypatch, tmp_path, capsys):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("DMC_HOME", str(home))
    read_only(monkeypatch, home)
    rc, err = _cli(capsys, *MAKE, "--out", tmp_path / "d.hdf5")
    _refused(rc, err, "data", home / "xml", "Read-only file system")


def test_a_read_only_runs_folder_is_one_line_naming_it(random_policy_files, monkeypatch, tmp_path, capsys):
    read_only(monkeypatch, tmp_path / "ro")
    rc, err = _cli(capsys, *_run_argv(random_policy_files, tmp_path / "ro" / "runs"))
    _refused(rc, err, "run", tmp_path / "ro" / "runs", "Read-only file system")


def test_a_read_only_report_folder_is_one_line_and_the_old_report_stays(monkeypatch, tmp_path, capsys):
    (tmp_path / "r.json").write_text(json.dumps(rec()))
    rc, err = _cli(capsys, "report", tmp_path / "r.json", "--out", tmp_path / "new", "--quiet")
    assert rc == 0, err
    read_only(monkeypatch, tmp_path / "ro")
    rc, err = _cli(capsys, "report", tmp_path / "r.json", "--out", tmp_path / "ro" / "rep", "--quiet")
    _refused(rc, err, "report", tmp_path / "ro" / "rep", "Read-only file system")
    before = {p: p.read_bytes() for p in (tmp_path / "new").rglob("*") if p.is_file()}
    read_only(monkeypatch, tmp_path / "new")  # an existing report in a folder that became read-only
    rc, err = _cli(capsys, "report", tmp_path / "r.json", "--out", tmp_path / "new", "--quiet")
    _refused(rc, err, "report", tmp_path / "new", "Read-only file system")
    assert {p: p.read_bytes() for p in (tmp_path / "new").rglob("*") if p.is_file()} == before


def test_report_out_that_is_an_existing_file_is_refused(tmp_path, capsys):
    (tmp_path / "r.json").write_text(json.dumps(rec()))
    out = tmp_path / "rep.html"
    out.write_text("<p>mine</p>")
    rc, err = _cli(capsys, "report", tmp_path / "r.json", "--out", out, "--quiet")
    _refused(rc, err, "report", f"--out {out}", "expected a folder")
    assert out.read_text() == "<p>mine</p>"


# ---- a full disk ------------------------------------------------------------------------------------


def test_a_full_disk_in_data_make_keeps_the_file_made_before(monkeypatch, tmp_path, capsys):
    out = tmp_path / "d.hdf5"
    assert _cli(capsys, *MAKE, "--out", out)[0] == 0
    before = out.read_bytes()
    full_disk(monkeypatch, tmp_path)
    rc, err = _cli(capsys, *MAKE, "--seed", "1", "--out", out)
    _refused(rc, err, "data", out, "No space left on device")
    assert out.read_bytes() == before and not _temps(tmp_path)


def test_a_full_disk_in_report_keeps_the_report_written_before(monkeypatch, tmp_path, capsys):
    (tmp_path / "r.json").write_text(json.dumps(rec()))
    out = tmp_path / "rep"
    assert _cli(capsys, "report", tmp_path / "r.json", "--out", out, "--quiet")[0] == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    (tmp_path / "s.json").write_text(json.dumps(rec("dmc")))
    full_disk(monkeypatch, out)
    rc, err = _cli(capsys, "report", tmp_path, "--out", out, "--quiet")
    _refused(rc, err, "report", out, "No space left on device")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before and not _temps(out)


def test_a_full_disk_in_a_run_folder_or_a_stage_is_one_line(random_policy_files, monkeypatch, tmp_path,
                                                            capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "notes.txt").write_text("kept")
    full_disk(monkeypatch, runs)
    rc, err = _cli(capsys, *_run_argv(random_policy_files, runs, "--name", "a"))
    _refused(rc, err, "run", runs / "a" / "run.json", "No space left on device")
    assert sorted(p.name for p in runs.iterdir()) == ["notes.txt"]  # the new run's folder is gone, the rest kept

    home = tmp_path / "home"
    monkeypatch.setenv("DMC_HOME", str(home))
    full_disk(monkeypatch, home / "stages")
    argv = _run_argv(random_policy_files, tmp_path / "runs2", "--name", "b")
    rc, err = _cli(capsys, *[("dmc-no-diffusion" if a == "iql" else a) for a in argv])
    _refused(rc, err, "run", home / "stages" / "scores", "scores.npy", "No space left on device")
    assert not (tmp_path / "runs2" / "b").exists() and not _temps(home)


def test_an_error_inside_an_atomic_write_keeps_its_own_file_name(tmp_path):
    """Only an OSError that names no file (or the hidden temp file) gets the path: another file's stays."""
    with pytest.raises(OSError) as e, atomic_path(tmp_path / "a.txt"):
        open(tmp_path / "missing" / "x")
    assert e.value.filename == str(tmp_path / "missing" / "x")
    with pytest.raises(TimeoutError) as e, atomic_path(tmp_path / "a.txt"):
        raise TimeoutError("timed out")  # no errno: str(e) would become "[Errno None] None: ..."
    assert str(e.value) == "timed out" and not _temps(tmp_path)


# ---- names too long for a file name -----------------------------------------------------------------


@pytest.mark.parametrize("length", [245, 250, NAME_MAX])
def test_an_atomic_write_of_a_long_name_fits_its_temp_name(tmp_path, length):
    path = tmp_path / ("r" * (length - 5) + ".json")  # a 240-character --name's published record, and longer
    write_text_atomic(path, "{}")
    assert path.read_text() == "{}" and not _temps(tmp_path)


def test_a_name_too_long_for_its_published_record_is_refused_before_any_work(random_policy_files, tmp_path, capsys):
    name = "r" * (NAME_MAX - 4)  # fits as a folder, not as NAME.json
    rc, err = _cli(capsys, *_run_argv(random_policy_files, tmp_path / "runs", "--name", name, "--publish",
                                      tmp_path / "pub"))
    _refused(rc, err, "run", "--name", "with --publish", f"at most {NAME_MAX - 5} characters")
    assert not (tmp_path / "runs").exists() and not (tmp_path / "pub").exists()


def test_a_300_character_task_name_does_not_fail_the_report(tmp_path):
    long_task = "hopper-" + "x" * 293
    for name, r in (("a.json", rec()), ("b.json", rec(task=long_task)), ("c.json", rec(task=long_task + "y"))):
        (tmp_path / name).write_text(json.dumps(r))
    written = write_report([tmp_path], tmp_path / "rep")
    curves = [Path(p) for p in written["figures"] if p.endswith("-curves.png")]
    assert len(curves) == 3 and all(p.is_file() and len(p.name) <= NAME_MAX for p in curves)
    assert len({p.name for p in curves}) == 3  # two long names that share their first 200 characters: two figures
    assert long_task in Path(written["md"]).read_text()  # the caption keeps the whole name


def test_mujoco_writes_no_log_file_into_the_current_folder(monkeypatch, tmp_path):
    from dmc.domains import make_env

    monkeypatch.chdir(tmp_path)
    make_env("halfcheetah-source").close()  # its XML warns that settotalmass is deprecated
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


# ---- a killed write's temp files --------------------------------------------------------------------

KILLED = """import os, signal, sys
from dmc.paths import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    open(tmp, "wb").write(b"half a file")
    if sys.argv[2] == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    print("ready", flush=True)
    sys.stdin.readline()  # the test writes the same file meanwhile
    open(tmp, "wb").write(b"the child's")
"""


def _child(path: Path, mode: str, **kw):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.Popen([sys.executable, "-c", KILLED, str(path), mode], env=env, text=True, **kw)


def test_the_temp_file_of_a_killed_write_is_removed_by_the_next_write_of_that_name(tmp_path):
    path = tmp_path / "k.hdf5"
    assert _child(path, "kill").wait(timeout=60) == -9
    (left,) = _temps(tmp_path)
    assert left.name.startswith(".k.hdf5.")
    write_text_atomic(tmp_path / "other.txt", "x")  # another name's write leaves it
    assert left.exists()
    write_hdf5(tiny(20), path)
    assert not left.exists() and not _temps(tmp_path)


def test_a_live_writers_temp_file_is_left_to_it(tmp_path):
    path = tmp_path / "k.txt"
    child = _child(path, "wait", stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline() == "ready\n"
        write_text_atomic(path, "the test's")
        assert len(_temps(tmp_path)) == 1  # the child's, still being written
        child.stdin.write("\n")
        child.stdin.close()
        assert child.wait(timeout=60) == 0
    finally:
        child.kill()
        child.wait()
    assert path.read_text() == "the child's" and not _temps(tmp_path)


def test_an_older_dmcs_temp_file_is_removed_once_stale_and_another_machines_is_kept(tmp_path):
    old, fresh = tmp_path / ".k.txt.abcd1234.tmp", tmp_path / ".k.txt.efgh5678.tmp"
    remote = tmp_path / ".k.txt.ffffff-1.ijkl9012.tmp"  # written by pid 1 of another host: not ours to judge
    for p in (old, fresh, remote):
        p.write_text("half")
    os.utime(old, (time.time() - STALE_AGE - 60,) * 2)
    os.utime(remote, (time.time() - STALE_AGE - 60,) * 2)
    keep = tmp_path / ".k.txt.x.abcd1234.tmp"  # a temp file of the name k.txt.x
    keep.write_text("other")
    write_text_atomic(tmp_path / "k.txt", "done")
    assert not old.exists() and fresh.exists() and remote.exists() and keep.exists()


# ---- doubtful data ----------------------------------------------------------------------------------


def test_rows_both_terminal_and_timeout_warn_naming_the_file():
    data = tiny(40)
    data.terminals[[3, 7]] = 1
    data.timeouts[[3, 7]] = 1
    warnings = check_for_domain(data, "both.hdf5", "hopper-gravity", "target")
    assert any(w.startswith("both.hdf5: 2 of 40 target rows (the first is row 3) are both a terminal and a timeout")
               for w in warnings), warnings
    assert not any("terminal and a timeout" in w for w in check_for_domain(tiny(40), "ok.hdf5", "hopper-gravity",
                                                                           "target"))


@pytest.fixture(scope="module")
def two_robots():
    """Random-policy rows of HalfCheetah and Walker2d (both 17 observations, 6 actions), as a file without
    ``metadata/domain`` (OTDF's) gives them."""
    from dmc.behavior import random_policy, rollout

    return {robot: rollout(domain, random_policy(6), size=200, seed=0).replace(metadata={})
            for robot, domain in (("halfcheetah", "halfcheetah-source"), ("walker2d", "walker2d-gravity"))}


def test_a_target_of_another_robot_with_the_same_widths_warns(two_robots):
    warnings = check_for_domain(two_robots["halfcheetah"], "hc.hdf5", "walker2d-gravity", "target")
    assert any(w.startswith("hc.hdf5: the target rows step like halfcheetah, not walker2d") for w in warnings), warnings
    assert not any("step like" in w for w in check_for_domain(two_robots["walker2d"], "w.hdf5", "walker2d-gravity",
                                                              "target"))


def test_the_same_file_as_source_and_target_warns_naming_it(tmp_path, capsys):
    s = tmp_path / "S.hdf5"
    write_hdf5(tiny(200, seed=0), s)
    (tmp_path / "link.hdf5").symlink_to(s)
    for t in (s, tmp_path / "link.hdf5"):
        assert check_pair(s, t) == [f"{t}: the target is the same file as the source {s}; the two domains' data are "
                                    "one dataset"]
    copy = tmp_path / "copy.hdf5"
    write_hdf5(tiny(200, seed=0), copy)
    assert check_pair(s, copy) == []  # without the data, two files are two datasets
    from dmc.data import load

    assert "the same rows as the source" in check_pair(s, copy, load(s), load(copy))[0]
    rc = main(["gap", "--source", str(s), "--target", str(s), "--out", str(tmp_path / "g.npz"), "--exact",
               "--no-figures", "--quiet"])
    assert rc == 0 and f"warning: {s}: the target is the same file as the source" in capsys.readouterr().err


def test_a_run_warns_when_source_and_target_are_one_dataset(random_policy_files, tmp_path, capsys):
    # one file given twice, and a copy (the same rows in another file): both said before any stage runs
    from dmc.experiments.pipeline import _load_datasets
    from dmc.experiments.profiles import get_run_profile
    from dmc.experiments.tasks import data_task

    src = random_policy_files / "source.hdf5"
    copy = tmp_path / "copy.hdf5"
    copy.write_bytes(src.read_bytes())
    for target, said in ((src, "is the same file as the source"), (copy, "has the same rows as the source")):
        _load_datasets(data_task(src, target), get_run_profile("demo"), src, target, quiet=True)
        err = capsys.readouterr().err
        assert f"[datasets] warning: {target}: the target {said}" in err, err
    other = random_policy_files / "target.hdf5"
    _load_datasets(data_task(src, other), get_run_profile("demo"), src, other, quiet=True)
    assert "warning" not in capsys.readouterr().err


# ---- a curve whose steps run backwards --------------------------------------------------------------


def test_a_curve_whose_steps_run_backwards_is_left_out_with_a_reason(tmp_path):
    backwards = [{"step": 200, "normalized": 2.0}, {"step": 100, "normalized": 1.0}]
    (tmp_path / "a.json").write_text(json.dumps(rec(curve=backwards)))
    (tmp_path / "b.json").write_text(json.dumps(rec("dmc")))
    runs, _, _, skipped = load_records([tmp_path])
    assert {r["algo"]: "curve" in r for r in runs} == {"iql": False, "dmc": True}  # its scores still count
    assert skipped == [{"from": str(tmp_path / "a.json"), "reason": "curve[1].step (100) is not after curve[0].step "
                        "(200): left out of the learning curves (its scores are counted)"}]


def test_the_dataset_child_says_an_os_error_in_one_line_for_its_parent(tmp_path, monkeypatch):
    # the child that makes a dataset on the reference kernels: a full disk or a read-only folder is
    # written to its error file as one line (the parent raises it as a DmcError), not a traceback
    from dmc.behavior import child

    def full_disk(*a, **kw):
        raise OSError(28, "No space left on device", str(tmp_path / "hopper.hdf5"))

    monkeypatch.setattr(child, "on_reference", lambda: True)
    monkeypatch.setattr("dmc.behavior.make.make_dataset", full_disk)
    error = tmp_path / "error.txt"
    args = {"domain": "hopper-source", "quality": "medium", "size": 10, "episodes": None, "seed": 0,
            "out": str(tmp_path / "hopper.hdf5"), "summary": str(tmp_path / "summary.json"), "error": str(error)}
    assert child.main([json.dumps(args)]) == 2
    assert error.read_text() == f"{tmp_path / 'hopper.hdf5'}: No space left on device"
    assert not (tmp_path / "summary.json").exists()
