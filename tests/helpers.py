"""Small datasets made inside tests."""

from __future__ import annotations

import numpy as np

from dmc.data import Transitions


def tiny(n: int = 20, obs_dim: int = 11, action_dim: int = 3, seed: int = 0, **overrides) -> Transitions:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n + 1, obs_dim)).astype(np.float32)
    kw = dict(
        observations=obs[:-1].copy(), actions=rng.uniform(-1, 1, (n, action_dim)), rewards=rng.normal(size=n),
        next_observations=obs[1:].copy(), terminals=np.zeros(n), timeouts=np.zeros(n),
    )
    kw["timeouts"][n // 2] = 1
    kw["terminals"][-1] = 1
    kw.update(overrides)
    return Transitions(**kw)
