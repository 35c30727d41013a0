"""A CVAE model of the target behaviour policy, pi_b^tar(a|s) (Eq. 11's regulariser).

BCQ/SPOT-style: encoder q(z|s,a), decoder a = tanh(D(s, z)), latent 2|A|, hidden 750. Its ELBO,
log p(a|s) >= E_q[-||a - D(s,z)||^2] - beta * KL(q || N(0, I)) (SPOT's estimate, beta 0.5, up to a
constant), is the log-likelihood the policy regulariser maximises. The official DmC code creates
this model but never trains it; here it is pre-trained on the target data before policy learning.

The same module is a generic conditional VAE p(x | c): ``CVAE(x_dim, squash=False)`` with the
condition c in the ``obs`` argument and x in the ``act`` argument models, e.g., s' given (s, a)
(BOSA's target-dynamics model, ``dmc.gap.dynamics``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState
from jax.scipy.special import logsumexp

from dmc.nn import CVAE, elbo

__all__ = ["CVAE", "CVAEConfig", "dataset_log_prob", "elbo", "init_cvae", "train_cvae"]


def dataset_log_prob(model: CVAE, params, obs, act, key, samples: int = 10, beta: float = 0.4):
    """The official DmC/SPOT-code ``dataset_prob``: log sum_m N(a; D(s, z_m), beta/4) over ``samples``
    latents z_m ~ q(z | s, a) (decoder std sqrt(beta/4), 0.316 at beta 0.4), per row. Unlike an IWAE
    bound it has no log p(z) - log q(z|s,a) term and no -log M: what the published code computes."""
    mean, log_std = model.apply(params, obs, act, method=CVAE.encode)
    eps = jax.random.normal(key, (samples, *mean.shape))
    z = mean[None] + jnp.exp(log_std)[None] * eps  # (M, B, latent)
    dec = model.apply(params, jnp.broadcast_to(obs[None], (samples, *obs.shape)), z, method=CVAE.decode)
    var = beta / 4.0
    log_pxz = (-0.5 * (act[None] - dec) ** 2 / var - 0.5 * jnp.log(2 * jnp.pi * var)).sum(-1)  # (M, B)
    return logsumexp(log_pxz, axis=0)


@dataclass(frozen=True)
class CVAEConfig:
    hidden: int = 750
    steps: int = 10_000
    batch: int = 256
    lr: float = 1e-3
    beta: float = 0.5


def init_cvae(key, obs_dim: int, action_dim: int, cfg: CVAEConfig) -> TrainState:
    model = CVAE(action_dim, cfg.hidden)
    params = model.init(key, jnp.zeros((1, obs_dim)), jnp.zeros((1, action_dim)), key)
    return TrainState.create(apply_fn=model.apply, params=params, tx=optax.adam(cfg.lr))


def train_cvae(key, obs, act, cfg: CVAEConfig = CVAEConfig(), chunk: int = 1000):
    """Pre-train on (obs, act) (the target data) for ``cfg.steps`` steps, fused in scans of ``chunk``."""
    obs, act = jnp.asarray(obs), jnp.asarray(act)
    model = CVAE(act.shape[1], cfg.hidden)
    key, k = jax.random.split(key)
    state = init_cvae(k, obs.shape[1], act.shape[1], cfg)

    def step(carry, _):
        state, key = carry
        key, k_idx, k_z = jax.random.split(key, 3)
        idx = jax.random.randint(k_idx, (cfg.batch,), 0, obs.shape[0])

        def loss_fn(p):
            return -elbo(model, p, obs[idx], act[idx], k_z, cfg.beta).mean()

        loss, g = jax.value_and_grad(loss_fn)(state.params)
        return (state.apply_gradients(grads=g), key), loss

    run = jax.jit(lambda s, k, n: jax.lax.scan(step, (s, k), None, length=n), static_argnums=2)
    losses = []
    done = 0
    while done < cfg.steps:
        n = min(chunk, cfg.steps - done)
        (state, key), loss = run(state, key, n)
        losses.append(float(loss.mean()))
        done += n
    return model, state.params, losses
