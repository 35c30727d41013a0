"""Minari datasets from a local folder (needs the optional extra: ``pip install dmc[minari]``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dmc.data.transitions import DatasetError, Transitions


def is_minari_dir(path: Path) -> bool:
    return (path / "data" / "metadata.json").is_file() or (path / "metadata.json").is_file()


def read_minari(path: "str | os.PathLike") -> Transitions:
    path = Path(path)
    data_dir = path / "data" if (path / "data" / "metadata.json").is_file() else path
    try:
        from minari import MinariDataset
    except ImportError:
        raise DatasetError("reading Minari datasets needs the 'minari' extra: pip install 'dmc[minari]'", str(path)) from None
    try:
        ds = MinariDataset(data_dir)
        episodes = list(ds.iterate_episodes())
    except Exception as e:  # minari raises many types for a broken folder
        raise DatasetError(f"not a readable Minari dataset: {e}", str(path)) from None
    if not episodes:
        raise DatasetError("the dataset has no episodes", str(path))
    parts = {k: [] for k in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")}
    for i, ep in enumerate(episodes):
        obs = np.asarray(ep.observations)
        if obs.dtype == object or obs.ndim != 2:
            raise DatasetError(f"episode {i}: only flat Box observations are supported", str(path), "observations")
        term = np.asarray(ep.terminations, dtype=np.float32)
        trunc = np.asarray(ep.truncations, dtype=np.float32)
        trunc[-1] = max(trunc[-1], 1.0 - term[-1])
        parts["observations"].append(obs[:-1])
        parts["next_observations"].append(obs[1:])
        parts["actions"].append(np.asarray(ep.actions))
        parts["rewards"].append(np.asarray(ep.rewards))
        parts["terminals"].append(term)
        parts["timeouts"].append(trunc)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    return Transitions(**arrays, origin=str(path), metadata={"format": "minari", "dataset_id": ds.spec.dataset_id})
