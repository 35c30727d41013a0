"""The package's layers and its acyclic import graph (pyproject's [tool.importlinter] contracts)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")

pytestmark = pytest.mark.skipif(not LINT.exists(), reason="import-linter is not installed (the test extra has it)")


def _lint(src: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(src)}
    return subprocess.run([str(LINT), str(ROOT / "pyproject.toml"), "--no-cache"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_the_package_keeps_its_layers_and_has_no_import_cycles(tmp_path):
    out = _lint(ROOT / "src", tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "3 kept, 0 broken" in out.stdout


def _copy(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    shutil.copytree(ROOT / "src" / "dmc", src / "dmc", ignore=shutil.ignore_patterns("weights", "__pycache__"))
    return src


def test_an_upward_import_breaks_the_layers(tmp_path):
    src = _copy(tmp_path)
    errors = src / "dmc" / "errors.py"
    errors.write_text(errors.read_text() + "\nimport dmc.cli  # noqa\n")
    out = _lint(src, tmp_path)
    assert out.returncode != 0
    assert "dmc.errors is not allowed to import dmc.cli" in out.stdout


def test_a_cycle_between_sibling_modules_is_reported(tmp_path):
    src = _copy(tmp_path)  # rollout -> kernels and kernels -> rollout: siblings of one layer, in a cycle
    for name, other in (("rollout", "kernels"), ("kernels", "rollout")):
        f = src / "dmc" / "behavior" / f"{name}.py"
        f.write_text(f.read_text() + f"\nfrom dmc.behavior import {other}  # noqa\n")
    out = _lint(src, tmp_path)
    assert out.returncode != 0
    assert "no import cycles between sibling modules or packages BROKEN" in out.stdout
