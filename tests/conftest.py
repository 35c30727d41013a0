"""Shared fixtures: an isolated cache, and the ../shared data (skipped with a reason where absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
OTDF = SHARED / "data" / "otdf"


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("DMC_HOME", str(tmp_path_factory.mktemp("dmc_home")))
    yield
    mp.undo()


@pytest.fixture
def otdf():
    """The folder of published OTDF target files in ../shared."""
    if not OTDF.is_dir():
        pytest.skip(f"needs the shared OTDF fixtures at {OTDF} (../shared is absent)")
    return OTDF
