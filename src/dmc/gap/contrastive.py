"""IGDF's contrastive score h(s, a, s') (Wen et al. 2024): target transitions are the positives,
source transitions the negatives.

Two encoders, phi(s, a) and psi(s') (MLPs (256, 256) -> 64), give the critic f = phi(s, a) . psi(s').
Each step takes B target transitions and B source transitions; for the target anchor (s_i, a_i) the
positive is its own s'_i and the negatives are the B source next states, and InfoNCE

  L = -E_i log [ exp f(s_i, a_i, s'_i) / (exp f(s_i, a_i, s'_i) + sum_j exp f(s_i, a_i, s'_src,j)) ]

is minimised for 7000 steps. The score of a source transition is h = sigmoid(f(s, a, s')) in (0, 1):
the critic's logit read as the probability that (s, a, s') is a target-consistent pair (IGDF weights
the source TD by alpha * h, and a TD weight must not be negative; see docs/baselines.md).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from dmc.data import Transitions
from dmc.gap.training import Standardizer, batched, fit_scan
from dmc.nn import MLP


@dataclass(frozen=True)
class ContrastiveConfig:
    hidden: tuple[int, ...] = (256, 256)
    dim: int = 64  # representation dimension (the paper's table: 16 or 64)
    steps: int = 7000  # encoder training steps
    batch: int = 128
    lr: float = 3e-4


class Encoders(nn.Module):
    dim: int
    hidden: tuple[int, ...] = (256, 256)

    def setup(self):
        self.phi = MLP((*self.hidden, self.dim))
        self.psi = MLP((*self.hidden, self.dim))

    def __call__(self, sa, nxt):
        return self.phi(sa), self.psi(nxt)

    def embed_next(self, nxt):
        return self.psi(nxt)

    def critic(self, sa, nxt):
        """f(s, a, s') = phi(s, a) . psi(s') for matching rows."""
        return (self.phi(sa) * self.psi(nxt)).sum(-1)


def infonce_loss(phi_t, psi_pos, psi_neg):
    """-log softmax of the positive among [positive, B source negatives], averaged over anchors."""
    pos = (phi_t * psi_pos).sum(-1, keepdims=True)
    logits = jnp.concatenate([pos, phi_t @ psi_neg.T], axis=1)
    return -jax.nn.log_softmax(logits, axis=1)[:, 0].mean()


@dataclass(frozen=True, eq=False)
class ContrastiveScore:
    cfg: ContrastiveConfig
    params: dict
    norm_sa: Standardizer
    norm_s: Standardizer
    losses: list

    def critic(self, data: Transitions) -> np.ndarray:
        """f(s, a, s') for each row."""
        f = _critic_fn(Encoders(self.cfg.dim, self.cfg.hidden))
        a, b = self.norm_sa, self.norm_s
        return batched(lambda sa, s2: f(self.params, a.mean, a.std, b.mean, b.std, sa, s2),
                       np.concatenate([data.observations, data.actions], 1), data.next_observations)

    def score(self, data: Transitions) -> np.ndarray:
        """h = sigmoid(f) in (0, 1): high = the transition looks like the target dynamics."""
        return (1.0 / (1.0 + np.exp(-self.critic(data).astype(np.float64)))).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _critic_fn(model: Encoders):
    def f(params, m_sa, s_sa, m_s, s_s, sa, s2):
        return model.apply(params, (sa - m_sa) / s_sa, (s2 - m_s) / s_s, method="critic")

    return jax.jit(f)


def train_contrastive(source: Transitions, target: Transitions, cfg: ContrastiveConfig = ContrastiveConfig(),
                      seed: int = 0, chunk: int = 1000) -> ContrastiveScore:
    src_sa = np.concatenate([source.observations, source.actions], 1)
    tar_sa = np.concatenate([target.observations, target.actions], 1)
    norm_sa = Standardizer.fit(src_sa, tar_sa)
    norm_s = Standardizer.fit(source.next_observations, target.next_observations)
    tar_sa_j, tar_s2 = jnp.asarray(norm_sa(tar_sa)), jnp.asarray(norm_s(target.next_observations))
    src_s2 = jnp.asarray(norm_s(source.next_observations))

    model = Encoders(cfg.dim, cfg.hidden)
    k_init, key = jax.random.split(jax.random.PRNGKey(seed))
    params = model.init(k_init, tar_sa_j[:1], tar_s2[:1])
    state = TrainState.create(apply_fn=model.apply, params=params, tx=optax.adam(cfg.lr))

    def step(carry):
        state, key = carry
        key, k_t, k_s = jax.random.split(key, 3)
        i_t = jax.random.randint(k_t, (cfg.batch,), 0, tar_sa_j.shape[0])
        i_s = jax.random.randint(k_s, (cfg.batch,), 0, src_s2.shape[0])

        def loss_fn(p):
            phi_t, psi_pos = model.apply(p, tar_sa_j[i_t], tar_s2[i_t])
            psi_neg = model.apply(p, src_s2[i_s], method="embed_next")
            return infonce_loss(phi_t, psi_pos, psi_neg)

        loss, g = jax.value_and_grad(loss_fn)(state.params)
        return (state.apply_gradients(grads=g), key), loss

    state, losses = fit_scan(state, step, key, cfg.steps, chunk)
    return ContrastiveScore(cfg, state.params, norm_sa, norm_s, losses)
