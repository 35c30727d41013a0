"""EDM (Karras et al. 2022): preconditioning, loss weight, noise sampling, the Heun sampler with churn.

A denoiser here is ``denoise(x, sigma) -> D(x; sigma)``, the preconditioned network output. Guidance
(Eq. 4 of the DmC paper) is applied to that output before the sampler sees it, see ``guided``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class EDMConfig:
    """The EDM constants; defaults are the paper's (Table 1 and Sec. 5)."""

    sigma_data: float = 1.0
    sigma_min: float = 0.002
    sigma_max: float = 80.0
    rho: float = 7.0
    P_mean: float = -1.2
    P_std: float = 1.2


# -- preconditioning, EDM Table 1 ("Ours" column) ---------------------------------------------------
def c_skip(sigma, sigma_data=1.0):
    return sigma_data**2 / (sigma**2 + sigma_data**2)


def c_out(sigma, sigma_data=1.0):
    return sigma * sigma_data / jnp.sqrt(sigma**2 + sigma_data**2)


def c_in(sigma, sigma_data=1.0):
    return 1.0 / jnp.sqrt(sigma**2 + sigma_data**2)


def c_noise(sigma):
    return 0.25 * jnp.log(sigma)


def loss_weight(sigma, sigma_data=1.0):
    """λ(σ) = (σ² + σ_data²) / (σ·σ_data)² (EDM Table 1), so that the effective weight of F is 1."""
    return (sigma**2 + sigma_data**2) / (sigma * sigma_data) ** 2


def precondition(net: Callable, x, sigma, sigma_data=1.0):
    """D(x; σ) = c_skip x + c_out F(c_in x, c_noise) (EDM Eq. 7). ``net(x_in, c_noise) -> F``; σ is (B,)."""
    s = sigma[:, None]
    return c_skip(s, sigma_data) * x + c_out(s, sigma_data) * net(c_in(s, sigma_data) * x, c_noise(sigma))


def sample_sigma(key, n, cfg: EDMConfig = EDMConfig()):
    """ln σ ~ N(P_mean, P_std²) (EDM Table 1, training)."""
    return jnp.exp(cfg.P_mean + cfg.P_std * jax.random.normal(key, (n,)))


def edm_loss(denoise: Callable, x0, key, cfg: EDMConfig = EDMConfig()):
    """E[λ(σ) ||D(x0 + σε; σ) − x0||²], the mean over dims and batch (EDM Eq. 2 / DmC Eq. 8)."""
    k_sigma, k_eps = jax.random.split(key)
    sigma = sample_sigma(k_sigma, x0.shape[0], cfg)
    noisy = x0 + sigma[:, None] * jax.random.normal(k_eps, x0.shape)
    err = jnp.mean((denoise(noisy, sigma) - x0) ** 2, axis=-1)
    return jnp.mean(loss_weight(sigma, cfg.sigma_data) * err)


# -- sampling, EDM Eq. 5 and Algorithm 2 ------------------------------------------------------------
def sigma_schedule(steps: int, cfg: EDMConfig = EDMConfig()):
    """σ_0 = σ_max > ... > σ_{N-1} = σ_min, then σ_N = 0 (EDM Eq. 5)."""
    i = jnp.arange(steps, dtype=jnp.float32)
    inv = 1.0 / cfg.rho
    denom = max(steps - 1, 1)
    sig = (cfg.sigma_max**inv + i / denom * (cfg.sigma_min**inv - cfg.sigma_max**inv)) ** cfg.rho
    return jnp.concatenate([sig, jnp.zeros(1)])


@dataclass(frozen=True)
class Churn:
    """Stochastic sampling (EDM Algorithm 2): S_churn 0 is the deterministic Heun sampler."""

    S_churn: float = 0.0
    S_min: float = 0.0
    S_max: float = float("inf")
    S_noise: float = 1.0


def heun_sample(denoise: Callable, key, shape, steps: int, cfg: EDMConfig = EDMConfig(), churn: Churn = Churn()):
    """EDM Algorithm 2: Heun's 2nd-order steps with optional churn; ``denoise(x, sigma(B,)) -> D``.

    The loop is a ``lax.scan`` (the last step, to σ = 0, is a plain Euler step), so a jitted caller
    compiles it once per (shape, steps). ``steps`` network evaluations cost 2·steps − 1.
    """
    sigmas = sigma_schedule(steps, cfg)
    gamma_max = min(churn.S_churn / steps, 2**0.5 - 1)
    gammas = jnp.where((sigmas >= churn.S_min) & (sigmas <= churn.S_max), gamma_max, 0.0)
    k0, k_loop = jax.random.split(key)
    x = sigmas[0] * jax.random.normal(k0, shape)
    batch = shape[0]

    def euler(x, i, s_cur, s_next, gamma):
        if churn.S_churn > 0:  # static: the deterministic sampler draws no extra noise
            s_hat = s_cur * (1 + gamma)
            eps = churn.S_noise * jax.random.normal(jax.random.fold_in(k_loop, i), shape)
            x_hat = x + s_cur * jnp.sqrt(gamma * (2 + gamma)) * eps  # = sqrt(s_hat² − s_cur²), never < 0
        else:
            s_hat, x_hat = s_cur, x
        d = (x_hat - denoise(x_hat, jnp.full((batch,), s_hat))) / s_hat
        return x_hat, s_hat, d, x_hat + (s_next - s_hat) * d

    def step(x, inp):
        i, s_cur, s_next, gamma = inp
        x_hat, s_hat, d, x_next = euler(x, i, s_cur, s_next, gamma)
        d2 = (x_next - denoise(x_next, jnp.full((batch,), s_next))) / s_next  # 2nd-order correction
        return x_hat + (s_next - s_hat) * 0.5 * (d + d2), None

    idx = jnp.arange(steps - 1)
    x, _ = jax.lax.scan(step, x, (idx, sigmas[:-2], sigmas[1:-1], gammas[:-2]))
    return euler(x, steps - 1, sigmas[-2], sigmas[-1], gammas[-2])[3]


def guided(denoise_cond: Callable, y, w: float):
    """Classifier-free guidance on the denoiser output (DmC Eq. 4): D̂ = w D(x, y) + (1 − w) D(x, ∅).

    ε = (x − D)/σ is affine in D, so mixing D with weights (w, 1 − w) is exactly Eq. 4 on ε.
    ``denoise_cond(x, sigma, y, null)`` takes ``null`` (B,) bool (True: the null token replaces y).
    w = 0 is unconditional and w = 1 conditional (one pass); otherwise both run as one batch of 2B.
    """
    w = float(w)

    def denoise(x, sigma):
        b = x.shape[0]
        if w == 0.0:
            return denoise_cond(x, sigma, y, jnp.ones((b,), bool))
        if w == 1.0:
            return denoise_cond(x, sigma, y, jnp.zeros((b,), bool))
        null = jnp.concatenate([jnp.zeros((b,), bool), jnp.ones((b,), bool)])
        both = denoise_cond(jnp.concatenate([x, x]), jnp.concatenate([sigma, sigma]),
                            jnp.concatenate([y, y]), null)
        return w * both[:b] + (1.0 - w) * both[b:]

    return denoise
