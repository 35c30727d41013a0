"""NumPy .npz datasets with D4RL key names, read without pickle.

Metadata (policy, domain, seed, ...) is stored as one JSON string under the key ``metadata``.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from dmc.data.hdf5 import missing_timeouts
from dmc.data.transitions import OPTIONAL, REQUIRED, DatasetError, Transitions
from dmc.paths import atomic_path


def _read_metadata(arr: np.ndarray) -> dict:
    """The ``metadata`` key as written by ``write_npz`` (a JSON object string); {} for anything else."""
    if arr.shape != () or arr.dtype.kind not in "US":
        return {}
    try:
        meta = json.loads(str(arr[()]))
    except ValueError:
        return {}
    return meta if isinstance(meta, dict) else {}


def read_npz(path: "str | os.PathLike") -> Transitions:
    path = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            arrays = {}
            metadata = _read_metadata(z["metadata"]) if "metadata" in keys else {}
            for key in REQUIRED + OPTIONAL:
                if key in keys:
                    arrays[key] = z[key]
                elif key == "timeouts":
                    arrays[key] = None
                elif key in REQUIRED:
                    raise DatasetError("missing", path, key)
    except (zipfile.BadZipFile, EOFError, OSError) as e:
        raise DatasetError(f"not a readable .npz file (empty, truncated or corrupt): {e}", path) from None
    except ValueError as e:  # object arrays need pickle, which is refused
        raise DatasetError(f"cannot read without pickle: {e}", path) from None
    if arrays.get("timeouts") is None:
        arrays["timeouts"] = missing_timeouts(arrays)
    return Transitions(**arrays, origin=path, metadata=metadata)


def write_npz(data: Transitions, path: "str | os.PathLike", metadata: dict | None = None) -> Path:
    """Write the D4RL keys (and the metadata as a JSON string) atomically."""
    path = Path(path)
    meta = {**data.metadata, **(metadata or {})}
    meta.pop("format", None)
    extra = {"metadata": np.array(json.dumps(meta, sort_keys=True, default=str))} if meta else {}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **data.arrays(), **extra)
    return path
