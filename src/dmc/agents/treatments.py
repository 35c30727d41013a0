"""Source-sample treatments: how a learner uses each source transition, given its gap score.

A treatment takes a sampled source batch (a dict with obs, act, rew, nxt, done and the per-sample
score ``w``) and returns it with TD weights ``omega`` (Eq. 10), and may change its rewards (DARA's
penalty, SRPO's shaping). DmC keeps the source samples whose score is at least the xi-quantile and
weights them by the score; IQL on source ∪ target keeps everything with weight 1. Baselines add
their own kinds here, next to these.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class Treatment:
    """``kind`` "dmc": omega = w 1(w >= w_xi) (Eq. 10); "uniform": omega = 1.

    ``xi`` is the fraction of each batch that is filtered out (xi = 50%: keep the top half). With
    ``threshold`` set, w_xi is that fixed value (a global quantile over the whole source set)
    instead of the per-batch quantile the official code uses.
    """

    kind: str = "dmc"
    xi: float = 0.5
    threshold: float | None = None

    def apply(self, src: dict) -> dict:
        """The batch with ``omega`` set from its scores ``w`` (which it drops)."""
        src = dict(src)
        src["omega"] = self.omega(src.pop("w"))
        return src

    def omega(self, w):
        if self.kind == "uniform":
            return jnp.ones_like(w)
        if self.kind == "dmc":
            cut = self.threshold if self.threshold is not None else jnp.quantile(w, self.xi)
            return w * (w >= cut).astype(w.dtype)  # omega(s, a, s') = w_k 1(w_k >= w_{k,xi%}), Eq. 10
        raise ValueError(f"unknown treatment {self.kind!r}; expected 'dmc' or 'uniform'")
