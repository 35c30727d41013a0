"""The offline learners' networks: twin Q, V, and a Gaussian actor with a tanh-bounded mean."""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from dmc.nn import MLP

# the paper's Table tab:hyper ("Max log std 2, Min log std -20", shared by every method) for the
# state-dependent head; the state-independent parameter keeps the toolkit's earlier [-5, 2]
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
PARAM_LOG_STD_MIN = -5.0
LOG_STD_FORMS = ("state", "param")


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
    """N(tanh(mu(s)), exp(log_std)).

    ``log_std="state"`` (default): a state-dependent head, the last layer's second half of
    2 x action_dim outputs, clamped to [-20, 2] (the paper's Table tab:hyper and the official actor);
    ``"param"``: one state-independent parameter clamped to [-5, 2] (IQL's and CORL's actor, the
    toolkit's earlier default). The deterministic action used for evaluation is ``tanh(mu(s))``.
    """

    action_dim: int
    hidden: tuple[int, ...] = (256, 256)
    log_std: str = "state"

    @nn.compact
    def __call__(self, obs):
        if self.log_std == "param":
            mean = jnp.tanh(MLP((*self.hidden, self.action_dim))(obs))
            log_std = self.param("log_std", nn.initializers.zeros, (self.action_dim,))
            return mean, jnp.clip(log_std, PARAM_LOG_STD_MIN, LOG_STD_MAX)
        if self.log_std != "state":
            raise ValueError(f"GaussianActor.log_std: expected one of {', '.join(LOG_STD_FORMS)}, got {self.log_std!r}")
        out = MLP((*self.hidden, 2 * self.action_dim))(obs)
        mu, log_std = jnp.split(out, 2, axis=-1)
        return jnp.tanh(mu), jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def gaussian_log_prob(mean, log_std, action):
    """log N(action; mean, exp(log_std)^2), summed over action dims."""
    z = (action - mean) * jnp.exp(-log_std)
    return (-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
