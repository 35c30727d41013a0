"""Transitions <-> the diffusion's vectors x = [s, a, r, s', terminal], and their standardisation.

Every dimension is standardised except the terminal, which stays 0/1 (as in SynthER). On the way
back the terminal is thresholded at 0.5 and the actions are clipped to the action bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmc.data import Transitions


@dataclass(frozen=True)
class Layout:
    obs_dim: int
    action_dim: int

    @property
    def x_dim(self) -> int:
        return 2 * self.obs_dim + self.action_dim + 2


def pack(data: Transitions) -> np.ndarray:
    """(N, 2·obs + act + 2) float32: s, a, r, s', terminal."""
    return np.concatenate([data.observations, data.actions, data.rewards[:, None], data.next_observations,
                           data.terminals[:, None]], axis=1).astype(np.float32)


def unpack(x: np.ndarray, layout: Layout, action_bounds=(-1.0, 1.0), terminal_threshold: float = 0.5,
           metadata: dict | None = None) -> Transitions:
    """Split raw (un-normalised) vectors into Transitions: terminal > threshold, actions clipped."""
    o, a = layout.obs_dim, layout.action_dim
    if x.shape[1] != layout.x_dim:
        raise ValueError(f"expected vectors of width {layout.x_dim}, got {x.shape[1]}")
    low, high = (np.broadcast_to(np.asarray(b, np.float32), (a,)) for b in action_bounds)
    n = len(x)
    return Transitions(
        observations=x[:, :o], actions=np.clip(x[:, o:o + a], low, high), rewards=x[:, o + a],
        next_observations=x[:, o + a + 1:2 * o + a + 1], terminals=(x[:, -1] > terminal_threshold).astype(np.float32),
        timeouts=np.zeros(n, np.float32), metadata=dict(metadata or {}),
    )


@dataclass(frozen=True, eq=False)
class Normalizer:
    """Per-dimension mean/std of x (the last, terminal, column left as is) and of the score y."""

    mean: np.ndarray
    std: np.ndarray
    y_mean: float = 0.0
    y_std: float = 1.0

    @classmethod
    def fit(cls, x: np.ndarray, y: np.ndarray | None = None, eps: float = 1e-6) -> "Normalizer":
        x = np.asarray(x, np.float64)
        mean, std = x.mean(0), x.std(0)
        std = np.where(std < eps, 1.0, std)  # a constant column is shifted, not blown up
        mean[-1], std[-1] = 0.0, 1.0  # the terminal is not standardised
        y_mean, y_std = 0.0, 1.0
        if y is not None:
            y = np.asarray(y, np.float64)
            y_mean, y_std = float(y.mean()), float(y.std())
            y_std = 1.0 if y_std < eps else y_std
        return cls(mean.astype(np.float32), std.astype(np.float32), y_mean, y_std)

    def normalize(self, x):
        return ((np.asarray(x, np.float32) - self.mean) / self.std).astype(np.float32)

    def unnormalize(self, x):
        return (np.asarray(x, np.float32) * self.std + self.mean).astype(np.float32)

    def normalize_y(self, y):
        return ((np.asarray(y, np.float64) - self.y_mean) / self.y_std).astype(np.float32)

    def to_dict(self) -> dict:
        return {"mean": self.mean, "std": self.std, "y_mean": self.y_mean, "y_std": self.y_std}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        return cls(np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32),
                   float(d["y_mean"]), float(d["y_std"]))
