"""The offline learners' networks: twin Q, V, and a Gaussian actor with a tanh-bounded mean."""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from dmc.nn import MLP

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class TwinQ(nn.Module):
    """Two independent Q(s, a) heads; returns (2, batch). IQL takes their minimum."""

    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, obs, act):
        x = jnp.concatenate([obs, act], -1)
        return jnp.stack([MLP((*self.hidden, 1), name=f"q{i}")(x)[..., 0] for i in range(2)])


class ValueNet(nn.Module):
    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        return MLP((*self.hidden, 1))(obs)[..., 0]


class GaussianActor(nn.Module):
    """N(tanh(mu(s)), exp(log_std)): a state-independent log-std, as in IQL's and CORL's actor.

    The deterministic action used for evaluation and for the CVAE regulariser is ``tanh(mu(s))``.
    """

    action_dim: int
    hidden: tuple[int, ...] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        mean = jnp.tanh(MLP((*self.hidden, self.action_dim))(obs))
        log_std = self.param("log_std", nn.initializers.zeros, (self.action_dim,))
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def gaussian_log_prob(mean, log_std, action):
    """log N(action; mean, exp(log_std)^2), summed over action dims."""
    z = (action - mean) * jnp.exp(-log_std)
    return (-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
