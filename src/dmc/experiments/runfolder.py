"""A run folder belongs to one run: ``run.json`` says what it was made from, ``.lock`` who uses it.

A rerun with the same inputs resumes from the folder's checkpoint; a run whose task, algorithm, seed,
budgets or input files differ is refused (exit 2) instead of resuming into, or relabelling, another
run's result. While a run trains, the folder is locked, so a second identical run exits at once
with a message instead of doing all the work again.
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path

from dmc.errors import DmcError
from dmc.paths import FolderBusy, folder_lock, remove_stale_temps, write_text_atomic

MANIFEST = "run.json"
# what a record of an older dmc (no run.json) tells about its run, to compare with a new manifest
_LEGACY_KEYS = ("task", "algo", "seed", "budgets")


# budget fields added after runs were made, with the value every earlier run had: an earlier
# manifest or record without them describes the same run as a new one with these values
LATER_BUDGETS = {"obs_norm": False, "learner_overrides": {}}


def _with_later_budgets(m: dict) -> dict:
    """An older manifest with what it implied: the later budget fields' defaults, and "native"
    physics (the domains before dmc.domains.PHYSICS existed), so an older run folder is resumed only
    by a run in the physics it was trained in."""
    if isinstance(m.get("budgets"), dict):
        m = {**m, "budgets": {**LATER_BUDGETS, **m["budgets"]}}
        m.setdefault("physics", "native")
    return m


def _canon(value) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def differences(old: dict, new: dict) -> list[str]:
    """The manifest keys whose values differ, each as 'key: old -> new' (long values shortened)."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if _canon(a) == _canon(b):
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{d}" for d in differences(a, b)]
        else:
            out.append(f"{key}: {_short(a)} -> {_short(b)}")
    return out


def _short(v) -> str:
    s = _canon(v)
    return s if len(s) <= 70 else s[:67] + "..."


def _check(out: Path, manifest: dict) -> None:
    """Raise if ``out`` holds another run's work; return if it is new or this run's own."""
    path = out / MANIFEST
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            raise DmcError(f"run folder {out}: {MANIFEST} is unreadable; remove the folder to start fresh") from None
        diff = differences(_with_later_budgets(old), manifest)
        if diff:
            raise DmcError(f"run folder {out} holds another run (it differs in {'; '.join(diff)}); "
                           "use another --name or --runs, or remove the folder to start fresh")
        return
    result, ckpt = out / "result.json", out / "checkpoint.msgpack"
    if result.exists():  # an older dmc's run: compare what its record says
        try:
            rec = json.loads(result.read_text())
        except ValueError:
            rec = {}
        old = {k: rec.get(k) for k in _LEGACY_KEYS}
        old["physics"] = rec.get("physics", "native")
        old["inputs"] = {k: (rec.get("inputs") or {}).get(k) for k in ("source", "target")}
        new = {k: manifest.get(k) for k in (*_LEGACY_KEYS, "physics")}
        new["inputs"] = manifest.get("inputs")
        diff = differences(_with_later_budgets(old), new)
        if diff:
            raise DmcError(f"run folder {out} holds another run's result (it differs in {'; '.join(diff)}); "
                           "use another --name or --runs, or remove the folder to start fresh")
    elif ckpt.exists():
        raise DmcError(f"run folder {out} holds a checkpoint without {MANIFEST} (made by an older dmc), so "
                       "what it was trained on cannot be checked; use another --name or --runs, or remove the "
                       "folder to start fresh")


@contextlib.contextmanager
def run_folder(out: Path, manifest: dict):
    """Claim ``out`` for the run ``manifest`` describes for the ``with`` block.

    Refuses another run's folder and a folder in use. If the block fails before anything worth
    keeping exists (no checkpoint, no result), a folder this call created is removed again."""
    out = Path(out)
    created = not out.exists()
    if not created:
        _check(out, manifest)  # before the lock: a refused folder is left exactly as it was
    try:
        with folder_lock(out, wait=False):
            _check(out, manifest)
            try:  # a manifest that cannot be written (a full disk) leaves no folder behind either
                if not (out / MANIFEST).exists():
                    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True, default=str))
                remove_stale_temps(out)
                yield out
            except BaseException:
                if created and not (out / "checkpoint.msgpack").exists() and not (out / "result.json").exists():
                    shutil.rmtree(out, ignore_errors=True)
                raise
    except FolderBusy as e:
        raise DmcError(f"run folder {out} is in use by another dmc run ({e.holder}); wait for it to finish, "
                       "or use another --name or --runs") from None
