"""Score files in, synthetic datasets out.

Scores: an ``.npz`` with an array ``scores`` (what ``dmc gap --out x.npz`` writes), a ``.npy``, or an
``.hdf5``/``.h5`` with a dataset ``scores`` (what ``write_synthetic`` writes). Synthetic data is one
self-contained file: the D4RL keys plus an extra key ``scores`` holding each sample's condition y.
D4RL readers (and ``dmc.data.load``) ignore the extra key.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import h5py
import numpy as np

from dmc.data import Transitions, write_hdf5
from dmc.errors import DmcError
from dmc.paths import atomic_path


def read_scores(path, n: int | None = None) -> np.ndarray:
    """The 1-D float32 scores in ``path``; with ``n``, their count must equal it (an error names the file)."""
    p = Path(path)
    if not p.is_file():
        raise DmcError(f"{p}: no such scores file")
    try:
        if p.suffix == ".npy":
            s = np.load(p, allow_pickle=False)
        elif p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                if "scores" not in z.files:
                    raise DmcError(f"{p}: no array 'scores' in the .npz (found: {', '.join(z.files) or 'none'})")
                s = z["scores"]
        elif p.suffix in (".hdf5", ".h5"):
            with h5py.File(p, "r") as f:
                if "scores" not in f:
                    raise DmcError(f"{p}: no dataset 'scores' in the HDF5 file")
                s = f["scores"][()]
        else:
            raise DmcError(f"{p}: unknown scores extension {p.suffix!r}; expected .npz, .npy, .hdf5 or .h5")
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise DmcError(f"{p}: cannot read scores ({e})") from None
    s = np.asarray(s)
    if s.ndim == 2 and 1 in s.shape:
        s = s.reshape(-1)
    if s.ndim != 1 or not np.issubdtype(s.dtype, np.number):
        raise DmcError(f"{p}: expected a 1-D numeric array of scores, got shape {s.shape} dtype {s.dtype}")
    if n is not None and len(s) != n:
        raise DmcError(f"{p}: {len(s)} scores but the source has {n} transitions; they must match one to one")
    if not np.all(np.isfinite(s)):
        raise DmcError(f"{p}: non-finite score at row {int(np.argmax(~np.isfinite(s)))}")
    return s.astype(np.float32)


def write_synthetic(data: Transitions, scores: np.ndarray, path) -> Path:
    """Write transitions + ``scores`` atomically; HDF5 (D4RL keys) or ``.npz`` by extension."""
    path = Path(path)
    scores = np.asarray(scores, np.float32)
    if len(scores) != len(data):
        raise DmcError(f"write_synthetic: {len(scores)} scores for {len(data)} transitions")
    if path.suffix == ".npz":
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **data.arrays(), scores=scores)
    elif path.suffix in (".hdf5", ".h5"):
        with atomic_path(path) as tmp:
            write_hdf5(data, tmp)
            with h5py.File(tmp, "a") as f:
                f.create_dataset("scores", data=scores, track_times=False)
    else:
        raise DmcError(f"{path}: unknown output extension {path.suffix!r}; expected .hdf5, .h5 or .npz")
    return path
