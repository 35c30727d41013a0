"""D4RL-format HDF5 (read and atomic write) and the ODRL/OTDF target files (read).

OTDF target files differ from D4RL's: no ``timeouts`` key (episode ends are recovered from
``next_observations[i] != observations[i+1]``), rewards (N,1) or (N,), float or bool terminals.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from dmc.data.transitions import OPTIONAL, DatasetError, Transitions
from dmc.paths import atomic_path

_CORE = ("observations", "actions", "rewards", "next_observations", "terminals")


def recover_timeouts(observations: np.ndarray, next_observations: np.ndarray, terminals: np.ndarray,
                     max_episode_steps: int = 1000) -> np.ndarray:
    """Timeouts for files without them: an episode ends without a terminal where s'_i != s_{i+1},
    or after ``max_episode_steps`` unbroken steps (the OTDF Ant file continues s' across a time-limit
    reset). The final row is left open: the file may have cut the episode short.
    """
    n = len(observations)
    ends = np.zeros(n, dtype=bool)
    if n > 1:
        ends[:-1] = np.any(next_observations[:-1] != observations[1:], axis=1)
    ends |= terminals != 0
    t = np.zeros(n, dtype=np.float32)
    start = 0
    for end in list(np.flatnonzero(ends)) + [n - 1]:
        for cut in range(start + max_episode_steps - 1, end, max_episode_steps):
            t[cut] = 1.0
        if end < n - 1 or (end - start + 1) % max_episode_steps == 0:
            t[end] = float(terminals[end] == 0)
        start = end + 1
    return t


def missing_timeouts(arrays: dict) -> np.ndarray:
    """Timeouts for a file without them: recovered where the arrays are consistent, else zeros
    (``Transitions`` then reports the inconsistency by key and row)."""
    obs, nxt, term = arrays["observations"], arrays["next_observations"], np.asarray(arrays["terminals"])
    if obs.ndim == 2 and nxt.shape == obs.shape and len(term) == len(obs):
        return recover_timeouts(obs, nxt, term.reshape(len(obs), -1)[:, 0])
    return np.zeros(len(obs), dtype=np.float32)


def _read_metadata(f: h5py.File) -> dict:
    meta = {}
    group = f.get("metadata")
    if isinstance(group, h5py.Group):
        for k, v in group.items():
            if isinstance(v, h5py.Dataset) and v.shape == ():
                x = v[()]
                meta[k] = x.decode() if isinstance(x, bytes) else (x.item() if hasattr(x, "item") else x)
        for k, x in group.attrs.items():
            meta[k] = x.decode() if isinstance(x, bytes) else (x.item() if hasattr(x, "item") else x)
    return meta


def available_memory() -> int:
    """Bytes of memory available to this process now: ``MemAvailable`` of /proc/meminfo where there
    is one, else the physical memory (``SC_PHYS_PAGES`` x ``SC_PAGE_SIZE``)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 1 << 62  # unknown: do not refuse


def _gib(n: int) -> str:
    if n >= 2**30:
        return f"{n / 2**30:.2f} GiB"
    return f"{n / 2**20:.2f} MiB" if n >= 2**20 else f"{n / 1e3:.1f} kB"


def check_declared_sizes(f: h5py.File, path: str, keys) -> None:
    """Refuse, before reading anything, a file whose arrays declare more bytes than memory has
    (a few KB of compressed HDF5 can declare 10^9 rows)."""
    avail = available_memory()
    total = 0
    for key in keys:
        node = f.get(key)
        if not isinstance(node, h5py.Dataset) or node.shape is None:
            continue
        nbytes = int(np.prod(node.shape, dtype=np.float64)) * node.dtype.itemsize
        total += nbytes
        if nbytes > avail or total > avail:
            what = f"declares shape {node.shape} {node.dtype} = {_gib(nbytes)}"
            if nbytes <= avail:
                what += f" (with the keys before it {_gib(total)})"
            raise DatasetError(f"{what}, more than the {_gib(avail)} of memory available; "
                               "expected a dataset that fits in memory", path, key)


def read_hdf5(path: "str | os.PathLike") -> Transitions:
    """Read a D4RL-format file, or an ODRL/OTDF target file (no ``timeouts``)."""
    path = str(path)
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"not a readable HDF5 file (empty, truncated or corrupt): {e}", path) from None
    keys = _CORE + ("timeouts",) + tuple(f"infos/{k}" for k in OPTIONAL)
    with f:
        check_declared_sizes(f, path, keys)
        arrays = {}
        for key in keys:
            if key not in f:
                if key in _CORE:
                    raise DatasetError("missing", path, key)
                continue
            node = f[key]
            if not isinstance(node, h5py.Dataset):
                raise DatasetError("expected an array, found a group", path, key)
            try:
                arrays[key.split("/")[-1]] = np.asarray(node[()])
            except OSError as e:
                raise DatasetError(f"cannot read (truncated or corrupt file): {e}", path, key) from None
        metadata = _read_metadata(f)
    for key in _CORE:
        if arrays[key].ndim == 0:
            raise DatasetError("expected an array, got a scalar", path, key)
    if "timeouts" not in arrays:
        arrays["timeouts"] = missing_timeouts(arrays)
        metadata.setdefault("format", "otdf")
    else:
        metadata.setdefault("format", "d4rl")
    return Transitions(**arrays, origin=path, metadata=metadata)


def write_hdf5(data: Transitions, path: "str | os.PathLike", metadata: dict | None = None) -> Path:
    """Write D4RL key names atomically: a temp file in the same folder, fsync, rename."""
    path = Path(path)
    meta = {**data.metadata, **(metadata or {})}
    meta.pop("format", None)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for key in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts"):
                arr = getattr(data, key)
                f.create_dataset(key, data=arr.astype(np.bool_) if key in ("terminals", "timeouts") else arr, track_times=False)
            for key in OPTIONAL:
                arr = getattr(data, key)
                if arr is not None:
                    f.create_dataset(f"infos/{key}", data=arr, track_times=False)
            group = f.create_group("metadata")
            for k, v in meta.items():
                if isinstance(v, (dict, list, tuple)):
                    v = json.dumps(v)
                group.create_dataset(k, data=v, track_times=False)
    return path
