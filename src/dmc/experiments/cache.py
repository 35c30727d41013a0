"""Content-addressed stage cache: a stage's output lives under a key hashed from its inputs and config.

A second run reuses what is already computed; a changed parameter recomputes only the stages that
depend on it. A stage's folder is complete once its ``stage.json`` exists (written last, atomically),
so a stage killed half-way is simply recomputed.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Callable

from dmc.paths import dmc_home, write_text_atomic


def stage_key(stage: str, config: dict, inputs: dict[str, str]) -> str:
    blob = json.dumps({"stage": stage, "config": config, "inputs": inputs}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def stage_folder(stage: str, config: dict, inputs: dict[str, str], root: Path | None = None) -> Path:
    """Where the stage with this config and these inputs lives (complete once its stage.json exists)."""
    return (root or dmc_home() / "stages") / stage / stage_key(stage, config, inputs)


def cached_stage(stage: str, config: dict, inputs: dict[str, str], compute: Callable[[Path], dict],
                 root: Path | None = None) -> tuple[Path, dict, bool]:
    """Run ``compute(folder) -> info`` unless the stage's folder is complete; return (folder, info, hit)."""
    key = stage_key(stage, config, inputs)
    folder = stage_folder(stage, config, inputs, root)
    marker = folder / "stage.json"
    if marker.exists():
        return folder, json.loads(marker.read_text())["info"], True
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    info = compute(folder)
    record = {"stage": stage, "key": key, "config": config, "inputs": inputs, "info": info,
              "seconds": time.time() - t0}
    write_text_atomic(marker, json.dumps(record, indent=2, default=str))
    return folder, info, False
