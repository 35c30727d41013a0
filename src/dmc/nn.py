"""Network building blocks every part shares: an MLP, a residual MLP, a random-Fourier embedding,
and the conditional VAE (BCQ/SPOT style) with its ELBO, which the policy prior and BOSA's
dynamics model both use.

All take ``dtype``: the dtype of the matmuls (parameters stay float32); float32 is the default
everywhere. ``jnp.bfloat16`` is for backends with fast bf16 matmuls (GPU tensor cores); on XLA:CPU
it measured slower than float32 even with AMX (BENCHMARKS.md, "Diffusion").
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

Activation = Callable[[jax.Array], jax.Array]


class MLP(nn.Module):
    """Dense layers with an activation between them (and after the last, if ``activate_final``)."""

    features: Sequence[int]
    activation: Activation = nn.relu
    activate_final: bool = False
    dtype: jnp.dtype | None = None

    @nn.compact
    def __call__(self, x):
        for i, f in enumerate(self.features):
            x = nn.Dense(f, dtype=self.dtype, name=f"dense_{i}")(x)
            if i < len(self.features) - 1 or self.activate_final:
                x = self.activation(x)
        return x


class ResidualBlock(nn.Module):
    """x + Dense(act(LN(x))): the SynthER residual block (LayerNorm optional, off in SynthER's config)."""

    activation: Activation = nn.relu
    layer_norm: bool = False
    dtype: jnp.dtype | None = None

    @nn.compact
    def __call__(self, x):
        h = nn.LayerNorm(dtype=self.dtype)(x) if self.layer_norm else x
        return x + nn.Dense(x.shape[-1], dtype=self.dtype)(self.activation(h))


class ResidualMLP(nn.Module):
    """Dense(width) -> ``depth`` residual blocks -> [LN] -> act -> Dense(out): SynthER's ResidualMLP."""

    width: int
    depth: int
    out_dim: int
    activation: Activation = nn.relu
    layer_norm: bool = False
    dtype: jnp.dtype | None = None

    @nn.compact
    def __call__(self, x):
        x = nn.Dense(self.width, dtype=self.dtype)(x)
        for _ in range(self.depth):
            x = ResidualBlock(self.activation, self.layer_norm, self.dtype)(x)
        if self.layer_norm:
            x = nn.LayerNorm(dtype=self.dtype)(x)
        # the output layer runs in float32 so the denoised value keeps full precision
        return nn.Dense(self.out_dim, dtype=jnp.float32)(self.activation(x).astype(jnp.float32))


class FourierEmbedding(nn.Module):
    """[t, sin(2π f t), cos(2π f t)] with fixed random frequencies f ~ N(0, 1) (width ``dim + 1``).

    The frequencies are a parameter so that a checkpoint holds them, but no gradient reaches them
    (random, not learned, Fourier features as in SynthER).
    """

    dim: int = 16

    @nn.compact
    def __call__(self, t):
        if self.dim % 2:
            raise ValueError(f"FourierEmbedding dim must be even, got {self.dim}")
        freqs = self.param("frequencies", nn.initializers.normal(1.0), (self.dim // 2,))
        freqs = jax.lax.stop_gradient(freqs)
        t = jnp.asarray(t, jnp.float32).reshape(-1, 1)
        angles = 2 * np.pi * t * freqs[None, :]
        return jnp.concatenate([t, jnp.sin(angles), jnp.cos(angles)], axis=-1)


class CVAE(nn.Module):
    """q(z | c, x), x = D(c, z). ``action_dim`` is the width of x; ``squash`` bounds x with tanh."""

    action_dim: int
    hidden: int = 750
    squash: bool = True

    def setup(self):
        latent = 2 * self.action_dim
        self.encoder = MLP((self.hidden, self.hidden, 2 * latent))
        self.decoder = MLP((self.hidden, self.hidden, self.action_dim))

    def encode(self, obs, act):
        mean, log_std = jnp.split(self.encoder(jnp.concatenate([obs, act], -1)), 2, -1)
        return mean, jnp.clip(log_std, -4.0, 15.0)

    def decode(self, obs, z):
        x = self.decoder(jnp.concatenate([obs, z], -1))
        return jnp.tanh(x) if self.squash else x

    def __call__(self, obs, act, key):
        mean, log_std = self.encode(obs, act)
        z = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        return self.decode(obs, z), mean, log_std


def elbo(model: CVAE, params, obs, act, key, beta: float = 0.5):
    """Per-sample ELBO, the estimate of log pi_b(a|s) used in Eq. 11 (one reparameterised z)."""
    recon, mean, log_std = model.apply(params, obs, act, key)
    kl = 0.5 * (mean**2 + jnp.exp(2 * log_std) - 1.0 - 2 * log_std).sum(-1)
    return -((recon - act) ** 2).sum(-1) - beta * kl


def torch_default_init(params, key):
    """``params`` re-drawn as PyTorch's ``nn.Linear`` initialises them: kernel and bias each
    U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (kaiming_uniform with a = sqrt(5)). An untrained network in
    this initialisation outputs near zero where Flax's (lecun-normal kernels, zero biases) does not:
    what an untrained official prior pulls towards."""
    from flax.traverse_util import flatten_dict, unflatten_dict

    flat = flatten_dict(params)
    layers = sorted({k[:-1] for k in flat if k[-1] == "kernel"})
    keys = jax.random.split(key, 2 * max(len(layers), 1))
    out = dict(flat)
    for i, layer in enumerate(layers):
        kernel = flat[(*layer, "kernel")]
        bound = 1.0 / np.sqrt(kernel.shape[0])
        out[(*layer, "kernel")] = jax.random.uniform(keys[2 * i], kernel.shape, kernel.dtype, -bound, bound)
        if (*layer, "bias") in flat:
            bias = flat[(*layer, "bias")]
            out[(*layer, "bias")] = jax.random.uniform(keys[2 * i + 1], bias.shape, bias.dtype, -bound, bound)
    return unflatten_dict(out)
