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

from dmc.nn import CVAE, elbo

__all__ = ["CVAE", "CVAEConfig", "elbo", "init_cvae", "train_cvae"]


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
