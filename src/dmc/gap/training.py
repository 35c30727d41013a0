"""What the learned gap estimators share: feature standardisation, scan-fused training, batched scoring.

The classifier (DARA), contrastive (IGDF) and dynamics (BOSA) estimators each train a small network
on (source, target) before policy learning and then score every source transition once; the
scores go into the ``scores`` stage cache like the k-NN scores do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True, eq=False)
class Standardizer:
    """Per-column (x - mean) / std, std floored so that constant columns are only shifted."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, *arrays: np.ndarray, eps: float = 1e-6) -> "Standardizer":
        x = np.concatenate([np.asarray(a, np.float64) for a in arrays])
        std = x.std(0)
        return cls(x.mean(0).astype(np.float32), np.where(std < eps, 1.0, std).astype(np.float32))

    def __call__(self, x):
        return (x - self.mean) / self.std


def fit_scan(state, step: Callable, key, steps: int, chunk: int = 1000):
    """Run ``step((state, key)) -> ((state, key), loss)`` ``steps`` times, fused ``chunk`` at a time.

    Returns the final state and the mean loss of each chunk (a short learning curve).
    """
    run = jax.jit(lambda s, k, n: jax.lax.scan(lambda c, _: step(c), (s, k), None, length=n),
                  static_argnums=2)
    losses, done = [], 0
    while done < steps:
        n = min(chunk, steps - done)
        (state, key), loss = run(state, key, n)
        losses.append(float(jnp.mean(loss)))
        done += n
    return state, losses


def batched(fn: Callable, *arrays: np.ndarray, batch: int = 8192) -> np.ndarray:
    """``fn(*rows)`` over blocks of ``batch`` rows of ``arrays``, concatenated as float32.

    Every block is padded to ``batch`` rows (the padding's outputs are dropped), so a jitted ``fn``
    compiles once whatever the number of rows.
    """
    n = len(arrays[0])
    out = []
    for i in range(0, n, batch):
        blocks = [np.asarray(a[i:i + batch], np.float32) for a in arrays]
        m = len(blocks[0])
        if m < batch:
            blocks = [np.concatenate([b, np.repeat(b[-1:], batch - m, 0)]) for b in blocks]
        out.append(np.asarray(fn(*(jnp.asarray(b) for b in blocks)))[:m])
    return np.concatenate(out).astype(np.float32)
