"""Summary statistics of a dataset, like the paper's table of target-dataset returns."""

from __future__ import annotations

import numpy as np

from dmc.data.transitions import Transitions


def summarize(data: Transitions) -> dict:
    """Sizes, dims, episodes and the per-episode return min/max/mean/std."""
    complete = data.episode_complete()
    # An episode cut short by the end of the file is left out of the return statistics, as in the
    # paper's table of target-dataset returns; it is reported as ``partial_episodes``.
    keep = complete if complete.any() else np.ones_like(complete)
    returns = data.episode_returns()[keep]
    lengths = data.episode_lengths()[keep]
    return {
        "file": data.origin,
        "n": len(data),
        "episodes": int(len(returns)),
        "partial_episodes": int((~keep).sum()),
        "obs_dim": data.obs_dim,
        "action_dim": data.action_dim,
        "terminals": int(data.terminals.sum()),
        "timeouts": int(data.timeouts.sum()),
        "has_qpos": data.qpos is not None,
        "episode_length": {"min": int(lengths.min()), "max": int(lengths.max()), "mean": float(lengths.mean())},
        "returns": {
            "min": float(returns.min()), "max": float(returns.max()),
            "mean": float(returns.mean()), "std": float(returns.std()),
        },
        "metadata": {k: v for k, v in data.metadata.items()},
    }
