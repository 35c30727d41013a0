"""SRPO (Xue et al. 2024) on the shared IQL learner: state-distribution reward shaping.

SRPO adds lambda log(zeta(s) / d_pi(s)) to the reward, zeta being the state distribution of high
value. Following the DmC paper's description of it: each step ranks the states of the batch
(source ∪ target) by the current state value V(s), labels the top rho N (rho = 0.5) "real" and the
rest "fake", takes one gradient step of a discriminator D(s) on those labels, and trains IQL with
the source rewards

  r_hat = r + lambda D(s) / (1 - D(s))                                 (the appendix's SRPO equation)

(lambda 0.1; the paper's table also lists 0.3). D/(1-D) is the discriminator's density-ratio
estimate zeta(s)/d(s); it is capped at ``max_ratio`` so that a saturated D cannot blow up a reward.
Target rewards are left as they are (they come from the target domain). The update wraps IQL's, so
it has the same signature and the one training loop runs it; the discriminator's state is
``SRPOState.disc``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState

from dmc.agents.state import IQLState, SRPOState, fields_of
from dmc.agents.treatments import keep_top
from dmc.nn import MLP


@dataclass(frozen=True)
class SRPOConfig:
    hidden: tuple[int, ...] = (256, 256)  # discriminator network
    lr: float = 3e-4
    ratio: float = 0.5  # rho: the fraction of each batch labelled real (the highest V(s))
    coef: float = 0.1  # lambda, the reward coefficient
    max_ratio: float = 10.0  # cap of D / (1 - D)


def srpo_bonus(d, cfg: SRPOConfig):
    """lambda D(s) / (1 - D(s)), with the ratio capped at ``cfg.max_ratio``."""
    ratio = d / jnp.maximum(1.0 - d, 1e-6)
    return cfg.coef * jnp.minimum(ratio, cfg.max_ratio)


def init_srpo(key, obs_dim: int, state: IQLState, cfg: SRPOConfig = SRPOConfig()) -> SRPOState:
    """IQL's state with the discriminator D(s) (one logit) added."""
    net = MLP((*cfg.hidden, 1))
    params = net.init(key, jnp.zeros((1, obs_dim)))
    disc = TrainState.create(apply_fn=net.apply, params=params, tx=optax.adam(cfg.lr))
    return SRPOState(**{**fields_of(state), "disc": disc})


def make_srpo_update(iql_update: Callable, cfg: SRPOConfig = SRPOConfig()) -> Callable:
    """``update(state, src, tar)``: train D one step, shape the source rewards, then IQL's update."""

    def update(state, src, tar):
        disc = state.disc
        obs = jnp.concatenate([src["obs"], tar["obs"]])
        v = state.v.apply_fn(state.v.params, obs)
        labels = jax.lax.stop_gradient(keep_top(v, cfg.ratio))  # top rho N by V(s): real (1), rest fake (0)

        def loss_fn(p):
            logit = disc.apply_fn(p, obs)[:, 0]
            return optax.sigmoid_binary_cross_entropy(logit, labels).mean()

        d_loss, g = jax.value_and_grad(loss_fn)(disc.params)
        disc = disc.apply_gradients(grads=g)
        d_src = jax.nn.sigmoid(disc.apply_fn(disc.params, src["obs"])[:, 0])
        bonus = jax.lax.stop_gradient(srpo_bonus(d_src, cfg))
        src = {**src, "rew": src["rew"] + bonus}
        new, metrics = iql_update(state, src, tar)  # IQL's update leaves the discriminator as it is
        return new.replace(disc=disc), {**metrics, "disc_loss": d_loss, "srpo_bonus": bonus.mean()}

    return update
