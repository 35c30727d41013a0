"""The tanh-Gaussian behaviour actor as NumPy layers, and the bridge between Flax actor params and
safetensors names (``Dense_0.kernel``): what the bundled policies, the SAC trainer and the policy
export share. It imports no JAX, so loading a policy to act does not pay for it.

The actor runs in NumPy when making datasets: a 2-layer MLP on a batch of a few envs is faster
without a jit dispatch, and its output does not depend on XLA's thread count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


@dataclass(frozen=True)
class NumpyActor:
    """The SAC tanh-Gaussian actor: layers of (W, b); the last outputs [mean, log_std]."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    name: str = ""

    def dist(self, obs: np.ndarray):
        x = np.asarray(obs, np.float32)
        for i, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if i < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        mean, log_std = np.split(x, 2, axis=-1)
        return mean, np.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)

    def __call__(self, obs: np.ndarray, rng: np.random.Generator, deterministic: bool = False) -> np.ndarray:
        mean, log_std = self.dist(obs)
        if deterministic:
            return np.tanh(mean)
        return np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape).astype(np.float32))


def actor_tensors(params) -> dict[str, np.ndarray]:
    """Flatten Flax actor params into safetensors names like ``Dense_0.kernel``."""
    from flax import serialization
    from flax.traverse_util import flatten_dict

    flat = flatten_dict(serialization.to_state_dict(params)["params"], sep=".")
    return {k: np.asarray(v, np.float32) for k, v in flat.items()}


def actor_from_tensors(t: dict[str, np.ndarray], name: str = "") -> NumpyActor:
    n = len({k.split(".")[0] for k in t})
    layers = tuple((t[f"Dense_{i}.kernel"], t[f"Dense_{i}.bias"]) for i in range(n))
    return NumpyActor(layers, name)
