"""Content-addressed stage cache: a stage's output lives under a key hashed from its inputs and config.

A second run reuses what is already computed; a changed parameter recomputes only the stages that
depend on it. A stage's folder is complete once its ``stage.json`` exists (written last, atomically).
``stage.json`` stores the sha256 of every file the stage wrote, and a hit is trusted only if each file
still has it: a file changed, truncated or deleted since is reported in one line and the stage is
recomputed. A stage being computed is locked, so a second process wanting it waits and reuses it.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Callable

from dmc.paths import dmc_home, file_sha256, folder_lock, remove_stale_temps, write_text_atomic

MARKER = "stage.json"


def stage_key(stage: str, config: dict, inputs: dict[str, str]) -> str:
    blob = json.dumps({"stage": stage, "config": config, "inputs": inputs}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def stages_root() -> Path:
    """This machine's stage cache: one folder per stage name, one per key under it."""
    return dmc_home() / "stages"


def stage_folder(stage: str, config: dict, inputs: dict[str, str], root: Path | None = None) -> Path:
    """Where the stage with this config and these inputs lives (complete once its stage.json exists)."""
    return (root or stages_root()) / stage / stage_key(stage, config, inputs)


def output_files(folder: Path) -> dict[str, str]:
    """sha256 of every file a stage wrote (not its marker, lock or leftover temp files)."""
    return {f.name: file_sha256(f) for f in sorted(folder.iterdir())
            if f.is_file() and f.name != MARKER and not f.name.startswith(".")}


def verify_stage(folder: Path) -> tuple[dict | None, str | None]:
    """(the marker's record, None) if the finished stage's files are as written, else (None, why).

    A marker written before hashes were stored (an older dmc) is adopted: its files are hashed now and
    the hashes added, so later changes are caught."""
    marker = folder / MARKER
    if not marker.exists():
        return None, None
    try:
        record = json.loads(marker.read_text())
        record["info"]  # noqa: B018 -- a marker without it is not one of ours
    except (ValueError, KeyError, TypeError, OSError) as e:
        return None, f"{marker} is unreadable ({type(e).__name__})"
    files = record.get("files")
    if files is None:  # made by an older dmc: adopt it as it is
        record["files"] = output_files(folder)
        write_text_atomic(marker, json.dumps(record, indent=2, default=str))
        return record, None
    for name, digest in files.items():
        path = folder / name
        if not path.is_file():
            return None, f"{path} is missing"
        if file_sha256(path) != digest:
            return None, f"{path} changed since it was written (sha256 mismatch)"
    return record, None


def cached_stage(stage: str, config: dict, inputs: dict[str, str], compute: Callable[[Path], dict],
                 root: Path | None = None) -> tuple[Path, dict, bool]:
    """Run ``compute(folder) -> info`` unless the stage's folder is complete and intact; return
    (folder, info, hit). ``compute`` writes its files into ``folder``."""
    key = stage_key(stage, config, inputs)
    folder = stage_folder(stage, config, inputs, root)
    record, why = verify_stage(folder)  # the common case, a hit, takes no lock
    if record is not None:
        return folder, record["info"], True
    with folder_lock(folder):  # wait for another process computing this stage, then use its result
        record, why = verify_stage(folder)
        if record is not None:
            return folder, record["info"], True
        if why is not None:
            print(f"[cache] {stage} stage {key}: {why}; recomputing it", file=sys.stderr, flush=True)
            for f in folder.iterdir():
                if f.name != ".lock":
                    shutil.rmtree(f) if f.is_dir() else f.unlink()
        remove_stale_temps(folder)
        t0 = time.time()
        info = compute(folder)
        record = {"stage": stage, "key": key, "config": config, "inputs": inputs, "info": info,
                  "seconds": time.time() - t0, "files": output_files(folder)}
        write_text_atomic(folder / MARKER, json.dumps(record, indent=2, default=str))
    return folder, info, False
