"""DARA's domain classifiers and reward penalty (Liu et al. 2022; DARC's classifier pair).

Two binary classifiers, both trained on balanced batches (as many source as target rows per step)
with Gaussian noise of std ``noise`` (1.0) added to their raw inputs during training:

  q_sa(tar | s, a)  and  q_sas(tar | s, a, s').

By Bayes' rule, logit q_sas - logit q_sa estimates log P_tar(s'|s,a) / P_src(s'|s,a), so the
penalty

  Delta_r(s, a, s') = [log q_sas(src|s,a,s') - log q_sas(tar|s,a,s')] - [log q_sa(src|s,a) - log q_sa(tar|s,a)]

is large for transitions the target dynamics would not produce. DARA trains on r - alpha clip(Delta_r)
(``Treatment("dara")``); ``classifier_score`` maps Delta_r to a DmC-style score in (0, 1] for the
``dmc-classifier`` ablation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from dmc.data import Transitions
from dmc.gap.training import Standardizer, batched, fit_scan
from dmc.nn import MLP


@dataclass(frozen=True)
class ClassifierConfig:
    hidden: tuple[int, ...] = (256, 256)
    steps: int = 10_000
    batch: int = 128  # rows from each domain per step
    lr: float = 3e-4
    noise: float = 1.0  # std of the Gaussian noise on the raw inputs while training (DARC/DARA)


@dataclass(frozen=True, eq=False)
class DomainClassifiers:
    """The trained pair; ``penalty(data)`` is Delta_r for each transition of ``data``."""

    cfg: ClassifierConfig
    params: dict  # {"sa": ..., "sas": ...}
    norm_sa: Standardizer
    norm_sas: Standardizer
    losses: list

    def logits(self, data: Transitions) -> tuple[np.ndarray, np.ndarray]:
        """(logit q_sa(tar|s,a), logit q_sas(tar|s,a,s')) for each row."""
        f = _logit_fn(self.cfg.hidden)
        sa = np.concatenate([data.observations, data.actions], 1)
        l_sa = batched(lambda x: f(self.params["sa"], self.norm_sa.mean, self.norm_sa.std, x), sa)
        l_sas = batched(lambda x: f(self.params["sas"], self.norm_sas.mean, self.norm_sas.std, x), data.sas())
        return l_sa, l_sas

    def penalty(self, data: Transitions) -> np.ndarray:
        l_sa, l_sas = self.logits(data)
        return (l_sa - l_sas).astype(np.float32)  # Delta_r = -(logit_sas - logit_sa): high = source-like


@functools.lru_cache(maxsize=8)
def _logit_fn(hidden: tuple[int, ...]):
    net = MLP((*hidden, 1))
    return jax.jit(lambda params, mean, std, x: net.apply(params, (x - mean) / std)[:, 0])


def train_domain_classifiers(source: Transitions, target: Transitions, cfg: ClassifierConfig = ClassifierConfig(),
                             seed: int = 0, chunk: int = 1000) -> DomainClassifiers:
    """Fit q_sa and q_sas to tell target rows (label 1) from source rows (label 0)."""
    src_sa = np.concatenate([source.observations, source.actions], 1)
    tar_sa = np.concatenate([target.observations, target.actions], 1)
    src_sas, tar_sas = source.sas(), target.sas()
    norm_sa, norm_sas = Standardizer.fit(src_sa, tar_sa), Standardizer.fit(src_sas, tar_sas)
    arrays = {k: jnp.asarray(v) for k, v in
              {"src_sa": src_sa, "tar_sa": tar_sa, "src_sas": src_sas, "tar_sas": tar_sas}.items()}

    net = MLP((*cfg.hidden, 1))
    k_sa, k_sas, key = jax.random.split(jax.random.PRNGKey(seed), 3)
    params = {"sa": net.init(k_sa, jnp.zeros((1, src_sa.shape[1]))),
              "sas": net.init(k_sas, jnp.zeros((1, src_sas.shape[1])))}
    state = TrainState.create(apply_fn=net.apply, params=params, tx=optax.adam(cfg.lr))
    labels = jnp.concatenate([jnp.zeros(cfg.batch), jnp.ones(cfg.batch)])
    norms = {"sa": norm_sa, "sas": norm_sas}

    def step(carry):
        state, key = carry
        key, k_s, k_t, k_n = jax.random.split(key, 4)
        i_s = jax.random.randint(k_s, (cfg.batch,), 0, len(source))
        i_t = jax.random.randint(k_t, (cfg.batch,), 0, len(target))

        def loss_fn(p):
            total = 0.0
            for j, name in enumerate(("sa", "sas")):
                x = jnp.concatenate([arrays[f"src_{name}"][i_s], arrays[f"tar_{name}"][i_t]])
                x = x + cfg.noise * jax.random.normal(jax.random.fold_in(k_n, j), x.shape)  # input noise
                logit = net.apply(p[name], norms[name](x))[:, 0]
                total = total + optax.sigmoid_binary_cross_entropy(logit, labels).mean()
            return total

        loss, g = jax.value_and_grad(loss_fn)(state.params)
        return (state.apply_gradients(grads=g), key), loss

    state, losses = fit_scan(state, step, key, cfg.steps, chunk)
    return DomainClassifiers(cfg, state.params, norm_sa, norm_sas, losses)


def classifier_score(penalty: np.ndarray, clip: float = 10.0) -> np.ndarray:
    """Delta_r -> w in (0, 1], high = close to target: DmC's Eq. 9 mapping w = 1 / (1 + rho - min rho)."""
    rho = np.clip(np.asarray(penalty, np.float64), -clip, clip)
    return (1.0 / (1.0 + (rho - rho.min()))).astype(np.float32)
