"""Made datasets have the same bytes whatever OpenBLAS kernels the making process runs on."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time

import pytest

from dmc.behavior import kernels
from dmc.behavior.make import default_path
from dmc.errors import DmcError

pytestmark = pytest.mark.skipif(not kernels.has_reference(),
                                reason="the reference kernels are OpenBLAS's on x86-64; not this machine's NumPy")


def _make(tmp_path, coretype: str, mode: str) -> str:
    """sha256 of ``dmc data make`` (hopper medium, 3000 rows) in a process started on ``coretype``."""
    out = tmp_path / f"{coretype}-{mode}.hdf5"
    env = {**os.environ, "OPENBLAS_CORETYPE": coretype, "DMC_DATASET_KERNELS": mode}
    code = ("import sys; from dmc.cli import main; sys.exit(main(['data', 'make', '--domain', 'hopper-source', "
            f"'--quality', 'medium', '--size', '3000', '--out', {str(out)!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return hashlib.sha256(out.read_bytes()).hexdigest()


def test_a_dataset_made_on_other_kernels_has_the_reference_bytes(tmp_path):
    # Sandybridge (AVX) runs on every AVX2 machine, and rounds its products otherwise than Haswell
    reference = _make(tmp_path, "Haswell", "reference")
    assert _make(tmp_path, "Sandybridge", "reference") == reference  # rolled out in a Haswell child
    assert _make(tmp_path, "Sandybridge", "native") != reference  # what every machine did before


def test_a_native_dataset_on_other_kernels_is_cached_under_its_own_name(monkeypatch):
    monkeypatch.setattr(kernels, "openblas_kernels", lambda: "SkylakeX")
    plain = "hopper-source-medium-n1000000-s0-v3.hdf5"
    assert default_path("hopper-source", "medium", 0, None, None).name == plain and kernels.needs_child()
    monkeypatch.setenv("DMC_DATASET_KERNELS", "native")
    assert default_path("hopper-source", "medium", 0, None, None).name == \
        "hopper-source-medium-n1000000-s0-v3-native-skylakex.hdf5" and not kernels.needs_child()
    monkeypatch.setattr(kernels, "openblas_kernels", lambda: "Haswell")  # native on the reference: the same bytes
    assert default_path("hopper-source", "medium", 0, None, None).name == plain
    monkeypatch.setenv("DMC_DATASET_KERNELS", "fast")
    with pytest.raises(DmcError, match=r"DMC_DATASET_KERNELS='fast': expected one of reference, native"):
        kernels.mode()


def test_an_error_in_the_child_is_the_parents_error_and_leaves_nothing(tmp_path):
    out = tmp_path / "d.hdf5"
    with pytest.raises(DmcError, match=r"child process failed \(exit 2\): unknown quality 'great'"):
        kernels.make_in_child("hopper-source", "great", 100, None, 0, out)
    assert list(tmp_path.iterdir()) == []  # no dataset, no temp folder


def test_the_child_ends_when_the_process_that_started_it_is_killed(tmp_path):
    """A killed ``dmc run`` must not leave its child writing the file the rerun's child writes."""
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    pid_file, out = tmp_path / "child.pid", tmp_path / "big.hdf5"
    args = {"domain": "hopper-source", "quality": "medium", "size": 10 ** 6, "episodes": None, "seed": 0,
            "out": str(out), "summary": str(tmp_path / "s.json"), "error": str(tmp_path / "e.txt")}
    child_code = (f"import os, sys; open({str(pid_file)!r}, 'w').write(str(os.getpid())); "
                  "from dmc.behavior import child; sys.exit(child.main(sys.argv[1:]))")
    parent_code = ("import os, subprocess, sys; subprocess.run([sys.executable, '-c', sys.argv[1], sys.argv[2]], "
                   "env={**os.environ, 'OPENBLAS_CORETYPE': 'Haswell'})")
    parent = subprocess.Popen([sys.executable, "-c", parent_code, child_code, json.dumps(args)])
    deadline = time.time() + 60
    while not (pid_file.exists() and pid_file.read_text()) and time.time() < deadline:
        time.sleep(0.1)
    child = int(pid_file.read_text())
    time.sleep(3.0)  # the child is past its prctl and its imports, rolling out
    parent.kill()
    parent.wait()
    deadline = time.time() + 20
    while _alive(child) and time.time() < deadline:
        time.sleep(0.1)
    if _alive(child):
        os.kill(child, 9)
        pytest.fail("the child went on after the process that started it was killed")
    assert not out.exists()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"  # a zombie has ended
    except FileNotFoundError:
        return False
