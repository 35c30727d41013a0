"""NumPy .npz datasets with D4RL key names, read without pickle."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from dmc.data.hdf5 import missing_timeouts
from dmc.data.transitions import OPTIONAL, REQUIRED, DatasetError, Transitions
from dmc.paths import atomic_path


def read_npz(path: "str | os.PathLike") -> Transitions:
    path = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            arrays = {}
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
    return Transitions(**arrays, origin=path)


def write_npz(data: Transitions, path: "str | os.PathLike") -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **data.arrays())
    return path
