"""The tracked docs and the package speak of the project, not of how its work was organised: no word for a
sitting of work (pytest's fixture scopes aside), no "issue <number>", no "the brief" or "the search tool"."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SITTING = "ses" + "sion"  # in two parts: the project's own scan of tracked files reads this file too
WORDS = re.compile(rf"\b{SITTING}s?\b|\bissues? #?\d+|\bthe brief\b|\bthe search tool\b", re.IGNORECASE)
FIXTURE_SCOPE = re.compile(rf"""scope\s*=\s*["']{SITTING}["']""")
SUFFIXES = {".md", ".py", ".txt", ".toml", ".yaml", ".yml", ".cfg", ".ini"}


def organisation_words(text: str) -> list[str]:
    """The lines of ``text`` that name how the work was organised, fixture scopes left out."""
    return [line.strip() for line in text.splitlines() if WORDS.search(FIXTURE_SCOPE.sub("", line))]


def tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("needs a git checkout")
    files = [ROOT / f for f in out.splitlines() if not f.startswith("results/")]  # records are data, not prose
    here = Path(__file__).resolve()  # this file spells the phrases out to test the check
    return [f for f in files if (f.suffix in SUFFIXES or f.name == "Makefile") and f.resolve() != here]


def test_the_check_catches_the_words_and_spares_fixture_scopes():
    assert organisation_words(f"made in the third {SITTING}\nsee issue 13\nper the brief")
    assert organisation_words(f"{SITTING.capitalize()}s: 3")
    assert organisation_words('@pytest.fixture(scope="session")\ntrain_seconds_all_sessions\nan issue') == []


def test_no_tracked_doc_or_source_file_names_how_the_work_was_organised():
    found = {str(f.relative_to(ROOT)): hits for f in tracked() if f.is_file()
             if (hits := organisation_words(f.read_text(errors="replace")))}
    assert found == {}, "\n".join(f"{f}: {h[0][:120]}" for f, h in found.items())
