"""Score files: ``.npz`` (read with ``allow_pickle=False``) or ``.hdf5``, config and input hashes as JSON."""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from dmc.errors import DmcError
from dmc.gap.knn import KnnResult
from dmc.paths import atomic_path

ARRAYS = ("scores", "rho", "nu_target", "nu_source", "nn_source_target", "nn_target_target", "rho_sa")


def save_scores(result: KnnResult, path: "str | os.PathLike", meta: dict | None = None,
                extra_arrays: dict[str, np.ndarray] | None = None) -> Path:
    """Write w as ``scores``, rho as ``rho`` and the neighbour distances; ``config`` is a JSON string
    holding the result's config, its ``extra`` and ``meta`` (e.g. input file hashes)."""
    path = Path(path)
    arrays = {k: getattr(result, k) for k in ARRAYS if getattr(result, k) is not None}
    arrays.update(extra_arrays or {})
    config = json.dumps({"config": result.config, "extra": result.extra, **(meta or {})}, default=float)
    if path.suffix == ".npz":
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays, config=np.array(config))
    elif path.suffix in (".hdf5", ".h5"):
        import h5py

        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                for k, v in arrays.items():
                    f.create_dataset(k, data=v)
                f.attrs["config"] = config
    else:
        raise DmcError(f"{path}: unknown extension {path.suffix!r} for a score file; expected .npz or .hdf5")
    return path


def load_scores(path: "str | os.PathLike") -> tuple[KnnResult, dict, dict]:
    """Read a score file back: the KnnResult, the extra arrays (e.g. ``oracle_gap``) and the metadata."""
    path = Path(path)
    if not path.exists():
        raise DmcError(f"{path}: no such file")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(str(arrays.pop("config")))
        else:
            import h5py

            with h5py.File(path, "r") as f:
                arrays = {k: f[k][()] for k in f.keys()}
                meta = json.loads(f.attrs["config"])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise DmcError(f"{path}: not a readable score file: {e}") from None
    kw = {k: arrays.pop(k, None) for k in ARRAYS}
    result = KnnResult(config=meta.pop("config"), extra=meta.pop("extra", {}), **kw)
    return result, arrays, meta
