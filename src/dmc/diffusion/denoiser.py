"""The denoiser network F_θ: SynthER's residual MLP, conditioned on the noise level and the score y.

The condition reaches the network: y goes through a small embedding MLP whose output is added to the
input projection, and a learned null embedding replaces it where ``null`` is set (classifier-free
training, DmC Eq. 8; the official DmC model accepts y and ignores it, which this avoids).
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from dmc.diffusion.edm import precondition
from dmc.nn import MLP, FourierEmbedding, ResidualMLP


class Denoiser(nn.Module):
    """F(x_in, c_noise, y, null) -> (B, out_dim). y is the (normalised) score, null (B,) bool."""

    out_dim: int
    width: int = 256
    blocks: int = 6
    dim_t: int = 128  # embedding width (SynthER's dim_t)
    fourier_dim: int = 16  # random Fourier features of c_noise (SynthER's learned_sinusoidal_dim)
    layer_norm: bool = False  # SynthER's config turns it off
    dtype: Any = None  # matmul dtype of the residual trunk (None: float32)

    @nn.compact
    def __call__(self, x, c_noise, y, null):
        t = MLP((self.dim_t, self.dim_t), activation=nn.silu, name="noise_embed")(
            FourierEmbedding(self.fourier_dim)(c_noise))
        c = MLP((self.dim_t, self.dim_t), activation=nn.silu, name="score_embed")(
            jnp.asarray(y, jnp.float32).reshape(-1, 1))
        null_emb = self.param("null_embedding", nn.initializers.normal(1.0), (self.dim_t,))
        c = jnp.where(jnp.asarray(null).reshape(-1, 1), null_emb[None, :], c)
        h = nn.Dense(self.dim_t, name="proj")(x) + t + c
        return ResidualMLP(self.width, self.blocks, self.out_dim, nn.relu, self.layer_norm, self.dtype,
                           name="trunk")(h)


def denoise_fn(module: Denoiser, params, sigma_data: float = 1.0):
    """D(x; σ, y, null): the preconditioned denoiser (EDM Eq. 7) for fixed parameters."""

    def denoise(x, sigma, y, null):
        return precondition(lambda xi, cn: module.apply(params, xi, cn, y, null), x, sigma, sigma_data)

    return denoise
