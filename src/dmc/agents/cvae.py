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
import numpy as np
import optax
from flax.training.train_state import TrainState
from jax.scipy.special import logsumexp

from dmc.nn import CVAE, elbo

__all__ = ["CVAE", "CVAEConfig", "dataset_log_prob", "elbo", "fold_state_norm", "init_cvae", "train_cvae", "training_loss"]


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


CVAE_LOSSES = ("spot", "sum")


@dataclass(frozen=True)
class CVAEConfig:
    """The prior's training. The paper: "the default config of SPOT" (Wu et al. 2022): 1e5 steps,
    batch 256, lr 1e-3, states normalised, loss = mean squared reconstruction error + 0.5 mean KL.
    ``loss="sum"`` (squared error and KL summed over dimensions, the KL at beta) and
    ``state_norm=False`` are the toolkit's earlier training."""

    hidden: int = 750
    steps: int = 100_000
    batch: int = 256
    lr: float = 1e-3
    beta: float = 0.5
    loss: str = "spot"
    state_norm: bool = True

    def __post_init__(self):
        if self.loss not in CVAE_LOSSES:
            raise ValueError(f"CVAEConfig.loss: expected one of {', '.join(CVAE_LOSSES)}, got {self.loss!r}")


def training_loss(model: CVAE, params, obs, act, key, beta: float, form: str):
    """The batch loss the prior is trained on: SPOT's mean(recon^2) + beta mean(KL) ("spot", each a
    mean over its dimensions) or the negative summed ELBO ("sum")."""
    if form == "sum":
        return -elbo(model, params, obs, act, key, beta).mean()
    recon, mean, log_std = model.apply(params, obs, act, key)
    kl = 0.5 * (mean**2 + jnp.exp(2 * log_std) - 1.0 - 2 * log_std)
    return ((recon - act) ** 2).mean() + beta * kl.mean()


def state_stats(obs, eps: float = 1e-3):
    """Mean and std (+ eps, SPOT's normaliser) of the states the prior is trained on."""
    obs = np.asarray(obs, np.float64)
    return obs.mean(0).astype(np.float32), (obs.std(0) + eps).astype(np.float32)


def fold_state_norm(params, mean, std, obs_dim: int):
    """The CVAE of raw states equal to one trained on (s - mean) / std: the normalisation folded into
    the first layer of the encoder and of the decoder (both take the state first), so every user
    of the prior keeps passing raw states. W x~ + b = (W / std) s + (b - (mean / std) W)."""
    p = jax.tree_util.tree_map(lambda x: x, params)  # new dicts: the caller's parameters stay as they are
    for part in ("encoder", "decoder"):
        layer = p["params"][part]["dense_0"]
        k = np.asarray(layer["kernel"])
        ks = k[:obs_dim] / std[:, None]
        layer["bias"] = jnp.asarray(np.asarray(layer["bias"]) - (mean / std) @ k[:obs_dim])
        layer["kernel"] = jnp.asarray(np.concatenate([ks, k[obs_dim:]]))
    return p


def init_cvae(key, obs_dim: int, action_dim: int, cfg: CVAEConfig) -> TrainState:
    model = CVAE(action_dim, cfg.hidden)
    params = model.init(key, jnp.zeros((1, obs_dim)), jnp.zeros((1, action_dim)), key)
    return TrainState.create(apply_fn=model.apply, params=params, tx=optax.adam(cfg.lr))


def train_cvae(key, obs, act, cfg: CVAEConfig = CVAEConfig(), chunk: int = 1000, on_chunk=None):
    """Pre-train on (obs, act) (the target data) for ``cfg.steps`` steps, fused in scans of ``chunk``.
    The returned parameters take raw states (``cfg.state_norm``'s normaliser is folded in).
    ``on_chunk(steps_done, params)``, if given, sees the raw-state parameters after every chunk."""
    obs_raw = np.asarray(obs, np.float32)
    mean, std = state_stats(obs_raw) if cfg.state_norm else (None, None)
    obs = jnp.asarray((obs_raw - mean) / std if cfg.state_norm else obs_raw)
    act = jnp.asarray(act)
    model = CVAE(act.shape[1], cfg.hidden)
    key, k = jax.random.split(key)
    state = init_cvae(k, obs.shape[1], act.shape[1], cfg)

    def step(carry, _):
        state, key = carry
        key, k_idx, k_z = jax.random.split(key, 3)
        idx = jax.random.randint(k_idx, (cfg.batch,), 0, obs.shape[0])

        def loss_fn(p):
            return training_loss(model, p, obs[idx], act[idx], k_z, cfg.beta, cfg.loss)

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
        if on_chunk is not None:
            on_chunk(done, _raw_state_params(state.params, cfg, mean, std, obs_raw.shape[1]))
    return model, _raw_state_params(state.params, cfg, mean, std, obs_raw.shape[1]), losses


def _raw_state_params(params, cfg: CVAEConfig, mean, std, obs_dim: int):
    return fold_state_norm(params, mean, std, obs_dim) if cfg.state_norm else params
