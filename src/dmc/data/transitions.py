"""The one in-memory dataset type: a frozen dataclass of float32 NumPy arrays, checked on construction."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from dmc.errors import DmcError

REQUIRED = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")
OPTIONAL = ("qpos", "qvel")


class DatasetError(DmcError):
    """Bad dataset input. The message names the file, the key and, where it applies, the row."""

    def __init__(self, message: str, file: str | None = None, key: str | None = None, row: int | None = None):
        self.file, self.key, self.row = file, key, row
        where = []
        if file:
            where.append(f"file {file}")
        if key:
            where.append(f"key {key!r}")
        if row is not None:
            where.append(f"row {row}")
        super().__init__(f"{', '.join(where)}: {message}" if where else message)


@dataclass(frozen=True, eq=False)
class Transitions:
    """N transitions. Rewards, terminals and timeouts are (N,); terminals/timeouts are 0/1 floats.

    ``origin`` names where the data came from (a file path) so that errors can point at it.
    ``metadata`` holds free-form string/number attributes (policy id, domain, seed, version).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    qpos: np.ndarray | None = None
    qvel: np.ndarray | None = None
    origin: str | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        for key in REQUIRED + OPTIONAL:
            value = getattr(self, key)
            if value is None:
                if key in REQUIRED:
                    raise DatasetError("missing", self.origin, key)
                continue
            arr = np.asarray(value)
            if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
                raise DatasetError(f"expected a numeric array, got dtype {arr.dtype}", self.origin, key)
            arr = arr.astype(np.float32, copy=False)
            if key in ("rewards", "terminals", "timeouts") and arr.ndim == 2 and arr.shape[1] == 1:
                arr = arr[:, 0]
            object.__setattr__(self, key, arr)
        n = len(self.observations)
        if n == 0:
            raise DatasetError("the dataset is empty", self.origin, "observations")
        expected_ndim = {"rewards": 1, "terminals": 1, "timeouts": 1}
        for key in REQUIRED + OPTIONAL:
            arr = getattr(self, key)
            if arr is None:
                continue
            want = expected_ndim.get(key, 2)
            if arr.ndim != want:
                raise DatasetError(f"expected {want} dimensions, got shape {arr.shape}", self.origin, key)
            if len(arr) != n:
                raise DatasetError(
                    f"has {len(arr)} rows but observations has {n}", self.origin, key, row=min(len(arr), n)
                )
            bad = ~np.isfinite(arr)
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                raise DatasetError("non-finite value (NaN or inf)", self.origin, key, row)
        if self.next_observations.shape[1] != self.obs_dim:
            raise DatasetError(
                f"width {self.next_observations.shape[1]} differs from observations' {self.obs_dim}",
                self.origin, "next_observations",
            )
        for key in ("terminals", "timeouts"):
            arr = getattr(self, key)
            off = (arr != 0) & (arr != 1)
            if off.any():
                row = int(np.argmax(off))
                raise DatasetError(f"expected 0 or 1, got {arr[row]}", self.origin, key, row)

    # -- shape facts -------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.observations)

    @property
    def obs_dim(self) -> int:
        return self.observations.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[1]

    # -- derived views -----------------------------------------------------------------------
    def episode_ends(self) -> np.ndarray:
        """Boolean (N,): the last transition of each episode (terminal, timeout, or the final row)."""
        ends = (self.terminals > 0) | (self.timeouts > 0)
        ends = ends.copy()
        ends[-1] = True
        return ends

    def episode_complete(self) -> np.ndarray:
        """Boolean per episode: it ended by a terminal or a timeout, not by the end of the file."""
        ends = np.flatnonzero(self.episode_ends())
        return (self.terminals[ends] > 0) | (self.timeouts[ends] > 0)

    def episode_returns(self) -> np.ndarray:
        ends = np.flatnonzero(self.episode_ends())
        cum = np.concatenate([[0.0], np.cumsum(self.rewards, dtype=np.float64)])
        starts = np.concatenate([[0], ends[:-1] + 1])
        return cum[ends + 1] - cum[starts]

    def episode_lengths(self) -> np.ndarray:
        ends = np.flatnonzero(self.episode_ends())
        return np.diff(np.concatenate([[-1], ends]))

    def select(self, index) -> "Transitions":
        """A subset of rows (index array or slice), metadata kept."""
        kw = {k: (None if getattr(self, k) is None else getattr(self, k)[index]) for k in REQUIRED + OPTIONAL}
        return Transitions(**kw, origin=self.origin, metadata=dict(self.metadata))

    def replace(self, **changes) -> "Transitions":
        return dataclasses.replace(self, **changes)

    def arrays(self) -> dict[str, np.ndarray]:
        """The data arrays by their D4RL key names (optional ones only where present)."""
        out = {k: getattr(self, k) for k in REQUIRED}
        out.update({k: getattr(self, k) for k in OPTIONAL if getattr(self, k) is not None})
        return out

    def sas(self) -> np.ndarray:
        """x = s ++ a ++ s' for every transition (the k-NN score's feature, Sec. 5.1)."""
        return np.concatenate([self.observations, self.actions, self.next_observations], axis=1)


def concatenate(parts: list[Transitions], origin: str | None = None) -> Transitions:
    """Stack datasets row-wise; optional keys survive only where every part has them."""
    if not parts:
        raise DmcError("concatenate needs at least one dataset")
    kw = {}
    for key in REQUIRED + OPTIONAL:
        vals = [getattr(p, key) for p in parts]
        kw[key] = None if any(v is None for v in vals) else np.concatenate(vals)
    return Transitions(**kw, origin=origin, metadata=dict(parts[0].metadata))
