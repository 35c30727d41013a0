"""Source-sample treatments: how a learner uses each source transition, given its gap score.

A treatment takes a sampled source batch (a dict with obs, act, rew, nxt, done and the per-sample
score ``w`` from the algorithm's gap estimator) and returns it with TD weights ``omega`` (Eq. 10),
and may change its rewards. Every algorithm's treatment is a row of ``KINDS``:

  kind         w is                                   omega / reward
  uniform      (unused)                               omega = 1                              (IQL)
  dmc          k-NN score in (0, 1]                   omega = w 1(w >= w_xi)                 (Eq. 10)
  dmc-filter   k-NN score in (0, 1]                   omega = 1(w >= w_xi)                   (appendix, w/o weighting q)
  dara         penalty Delta_r (high = source-like)   omega = 1, r <- r - alpha clip(Delta_r, +-clip)   (DARA)
  igdf         contrastive score h in (0, 1)          omega = alpha h 1(h in the top 1-xi of the batch) (IGDF)
  otdf         OT deviation d <= 0                    d^ = (d - max d) / (max d - min d) in the batch,
                                                      omega = exp(d^) 1(d in the top 1-xi of the batch) (OTDF)
  bosa         target-dynamics log-lik (relative)     omega = 1(w > threshold), threshold log(0.01)     (BOSA)

With ``drop_filtered`` (the default for the filtering kinds dmc, dmc-filter and otdf) the batch that
leaves ``apply`` holds only the kept rows: the int(B (1 - xi)) highest-scoring ones, as
``torch.topk`` picks them in the official DmC and OTDF code, so the filtered rows reach none of V, Q
and pi. Without it every sampled row stays and the filtered ones only get omega = 0 in Q's loss.

SRPO's reward shaping needs a discriminator trained during learning, so it lives in its learner
(``dmc.agents.srpo``) with ``uniform`` here; BOSA's value penalty lives in ``dmc.agents.bosa``.
Everything here is jnp with static shapes, so it runs inside the jitted, scanned training step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp

BOSA_THRESHOLD = math.log(0.01)


def keep_top(w, frac: float):
    """1 for the int(B * frac) highest entries of w (ties at the cut kept), else 0 (torch.topk's choice)."""
    n = w.shape[0]
    k = max(1, int(n * frac))
    cut = jnp.sort(w)[n - k]
    return (w >= cut).astype(w.dtype)


def _ones(t: "Treatment", w):
    return jnp.ones_like(w)


def _dmc_keep(t: "Treatment", w):
    cut = t.threshold if t.threshold is not None else jnp.quantile(w, t.xi)
    return (w >= cut).astype(w.dtype)


def _dmc(t: "Treatment", w):
    return w * _dmc_keep(t, w)  # omega(s, a, s') = w_k 1(w_k >= w_{k,xi%}) (Eq. 10)


def _igdf(t: "Treatment", w):
    return t.alpha * w * keep_top(w, 1.0 - t.xi)  # alpha h 1(h > h_xi%) (IGDF's L_Q)


def _otdf(t: "Treatment", w):
    lo, hi = w.min(), w.max()
    d_hat = (w - hi) / jnp.maximum(hi - lo, 1e-8)  # per-batch min-max to [-1, 0], as OTDF's code
    return jnp.exp(d_hat) * keep_top(w, 1.0 - t.xi)


def _bosa(t: "Treatment", w):
    eps = BOSA_THRESHOLD if t.threshold is None else t.threshold
    return (w > eps).astype(w.dtype)  # 1(P_hat_tar(s'|s,a) > eps') (BOSA's L_mix)


def _dara_reward(t: "Treatment", rew, w):
    return rew - t.alpha * jnp.clip(w, -t.clip, t.clip)  # r_hat = r - alpha Delta_r (DARA)


@dataclass(frozen=True)
class Kind:
    """One treatment kind: its TD weight, its reward change (None: rewards as they are) and whether its
    official code selects the kept rows before every loss (so ``drop_filtered`` applies)."""

    omega: Callable
    reward: Callable | None = None
    droppable: bool = False


KINDS: dict[str, Kind] = {
    "uniform": Kind(_ones),
    "dmc": Kind(_dmc, droppable=True),
    "dmc-filter": Kind(_dmc_keep, droppable=True),  # without weighting: 1(w_k >= w_{k,xi%})
    "dara": Kind(_ones, reward=_dara_reward),
    "igdf": Kind(_igdf),
    "otdf": Kind(_otdf, droppable=True),
    "bosa": Kind(_bosa),
}
DROPPABLE = tuple(name for name, kind in KINDS.items() if kind.droppable)


@dataclass(frozen=True)
class Treatment:
    """A source-sample treatment (see the module docstring for each ``kind``).

    ``xi`` is the fraction of each batch that is filtered out (dmc: 50%, keep the top half; igdf:
    25%, keep 75%; otdf: 20%, keep 80%). With ``threshold`` set, dmc's w_xi is that fixed value
    (a global quantile over the whole source set) instead of the per-batch quantile the official
    code uses; for bosa it is eps'. ``alpha`` is DARA's penalty coefficient or IGDF's importance
    coefficient; ``clip`` bounds DARA's penalty.
    """

    kind: str = "dmc"
    xi: float = 0.5
    threshold: float | None = None
    alpha: float = 1.0
    clip: float = 10.0
    drop_filtered: bool = False

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown treatment {self.kind!r}; expected one of {', '.join(KINDS)}")
        if self.drop_filtered and self.kind not in DROPPABLE:
            raise ValueError(f"treatment {self.kind!r} filters nothing to drop; drop_filtered is for "
                             f"{', '.join(DROPPABLE)}")

    def apply(self, src: dict) -> dict:
        """The batch with ``omega`` set from its scores ``w`` (which it drops), rewards changed where the
        kind says, and with ``drop_filtered`` only the kept rows (``kept_frac`` says how many)."""
        src = dict(src)
        w = src.pop("w")
        src["omega"] = self.omega(w)
        if KINDS[self.kind].reward is not None:
            src["rew"] = self.reward(src["rew"], w)
        if self.drop_filtered:
            n = w.shape[0]
            k = max(1, int(n * (1.0 - self.xi)))
            _, idx = jax.lax.top_k(w, k)  # the official code's torch.topk(score, keep_batch_size)
            src = {key: v[idx] for key, v in src.items()}
            src["kept_frac"] = jnp.asarray(k / n, jnp.float32)
        return src

    def reward(self, rew, w):
        """The source rewards the learner sees (only DARA changes them)."""
        change = KINDS[self.kind].reward
        return rew if change is None else change(self, rew, w)

    def omega(self, w):
        return KINDS[self.kind].omega(self, w)
