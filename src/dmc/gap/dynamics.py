"""BOSA's target-dynamics model: an ensemble of CVAEs p_hat_tar(s' | s, a) trained on the target data.

Each member is the CVAE of ``dmc.nn`` used as a generic conditional VAE: the condition is
the standardised (s, a), the modelled variable the standardised state change s' - s (standardised
with the target data's statistics). Its ELBO (SPOT's form, beta 0.5, averaged over ``num_samples``
latent draws) estimates log p_hat_tar(s' | s, a) up to a constant; the ensemble averages the members.

BOSA keeps a source transition's TD error only where p_hat_tar(s'|s,a) > eps' with eps' = log(0.01)
read as a log-likelihood threshold. An ELBO's constant is unknown, so the score used here is relative
to the target data itself:

  score(s, a, s') = log p_hat_tar(s' | s, a) - median over the target data of log p_hat_tar,

and ``Treatment("bosa", threshold=log(0.01))`` keeps the transitions at least 1% as likely under the
target model as a typical target transition (see docs/baselines.md).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from dmc.nn import CVAE, elbo
from dmc.data import Transitions
from dmc.gap.training import Standardizer, batched, fit_scan


@dataclass(frozen=True)
class DynamicsConfig:
    ensemble: int = 5
    hidden: int = 256
    steps: int = 10_000
    batch: int = 256
    lr: float = 1e-3
    beta: float = 0.5
    num_samples: int = 10  # latent draws per transition when scoring


def _cond(data: Transitions) -> np.ndarray:
    return np.concatenate([data.observations, data.actions], 1)


def _delta(data: Transitions) -> np.ndarray:
    return data.next_observations - data.observations


@dataclass(frozen=True, eq=False)
class DynamicsModel:
    cfg: DynamicsConfig
    params: dict  # every leaf has a leading ensemble axis
    norm_c: Standardizer
    norm_x: Standardizer
    reference: float  # median log-likelihood of the target data it was trained on
    losses: list

    @property
    def module(self) -> CVAE:
        return CVAE(len(self.norm_x.mean), self.cfg.hidden, squash=False)

    def log_likelihood(self, data: Transitions, seed: int = 0) -> np.ndarray:
        """Ensemble-mean ELBO of s' given (s, a), per transition (N,)."""
        return _log_likelihood(self.params, self.norm_c, self.norm_x, self.cfg, data, seed)

    def score(self, data: Transitions) -> np.ndarray:
        """log p_hat_tar(s'|s,a) relative to a typical target transition: log(0.01) = 100x less likely."""
        return (self.log_likelihood(data) - self.reference).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _ll_fn(model: CVAE, num_samples: int, beta: float):
    def f(params, key, c, x):
        def member(p):
            keys = jax.random.split(key, num_samples)
            return jax.vmap(lambda k: elbo(model, p, c, x, k, beta))(keys).mean(0)

        return jax.vmap(member)(params).mean(0)

    return jax.jit(f)


def _log_likelihood(params, norm_c: Standardizer, norm_x: Standardizer, cfg: DynamicsConfig, data: Transitions,
                    seed: int = 0) -> np.ndarray:
    f = _ll_fn(CVAE(len(norm_x.mean), cfg.hidden, squash=False), cfg.num_samples, cfg.beta)
    key = jax.random.PRNGKey(seed)
    return batched(lambda c, x: f(params, key, c, x), norm_c(_cond(data)), norm_x(_delta(data)), batch=4096)


def train_dynamics(target: Transitions, cfg: DynamicsConfig = DynamicsConfig(), seed: int = 0,
                   chunk: int = 1000) -> DynamicsModel:
    c_np, x_np = _cond(target), _delta(target)
    norm_c, norm_x = Standardizer.fit(c_np), Standardizer.fit(x_np)
    c, x = jnp.asarray(norm_c(c_np)), jnp.asarray(norm_x(x_np))
    model = CVAE(x.shape[1], cfg.hidden, squash=False)
    k_init, key = jax.random.split(jax.random.PRNGKey(seed))
    init_keys = jax.random.split(k_init, cfg.ensemble)
    params = jax.vmap(lambda k: model.init(k, c[:1], x[:1], k))(init_keys)
    state = TrainState.create(apply_fn=model.apply, params=params, tx=optax.adam(cfg.lr))

    def member_loss(p, k):
        k_idx, k_z = jax.random.split(k)
        idx = jax.random.randint(k_idx, (cfg.batch,), 0, c.shape[0])  # each member its own batches
        return -elbo(model, p, c[idx], x[idx], k_z, cfg.beta).mean()

    def step(carry):
        state, key = carry
        key, k = jax.random.split(key)
        keys = jax.random.split(k, cfg.ensemble)
        loss, g = jax.value_and_grad(lambda p: jax.vmap(member_loss)(p, keys).sum())(state.params)
        return (state.apply_gradients(grads=g), key), loss / cfg.ensemble

    state, losses = fit_scan(state, step, key, cfg.steps, chunk)
    reference = float(np.median(_log_likelihood(state.params, norm_c, norm_x, cfg, target)))
    return DynamicsModel(cfg, state.params, norm_c, norm_x, reference, losses)
