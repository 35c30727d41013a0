"""Training the denoiser: EDM loss with classifier-free condition dropout, AdamW + cosine, EMA.

``steps_per_call`` steps are fused into one jitted ``lax.scan``; batches, noise and the null mask are
drawn inside it from ``fold_in(key(seed), step)``, so the run depends only on (data, profile, seed)
and a resumed run replays exactly the same steps. Chunks always end on multiples of
``steps_per_call``, so a killed run resumed from its checkpoint ends bitwise identical (on CPU) to an
uninterrupted one. Checkpoints are ``flax.serialization`` msgpack, written atomically.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import flax.serialization as fser
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from tqdm import tqdm

from dmc.diffusion.denoiser import Denoiser, denoise_fn
from dmc.diffusion.edm import EDMConfig, edm_loss
from dmc.diffusion.profiles import Profile
from dmc.errors import DmcError

FORMAT = "dmc.diffusion.checkpoint/1"


@struct.dataclass
class TrainState:
    step: jax.Array
    params: Any
    ema: Any
    opt_state: Any


def make_module(p: Profile, x_dim: int) -> Denoiser:
    dtype = jnp.bfloat16 if p.matmul_dtype == "bfloat16" else None
    return Denoiser(out_dim=x_dim, width=p.width, blocks=p.blocks, dim_t=p.dim_t, fourier_dim=p.fourier_dim,
                    layer_norm=p.layer_norm, dtype=dtype)


def make_optimizer(p: Profile) -> optax.GradientTransformation:
    """AdamW (kernels decayed only) with a cosine decay to 0 over ``train_steps``, grad-norm clip."""
    return _optimizer(p.lr, p.train_steps, p.adam_b2, p.weight_decay, p.grad_clip)


@functools.lru_cache(maxsize=32)
def _optimizer(lr, train_steps, b2, weight_decay, grad_clip):
    schedule = optax.cosine_decay_schedule(lr, max(train_steps, 1))
    decay_mask = lambda params: jax.tree_util.tree_map_with_path(
        lambda path, _: getattr(path[-1], "key", None) == "kernel", params)
    return optax.chain(optax.clip_by_global_norm(grad_clip),
                       optax.adamw(schedule, b1=0.9, b2=b2, weight_decay=weight_decay, mask=decay_mask))


def init_state(module: Denoiser, tx, x_dim: int, seed: int) -> TrainState:
    return compiled(module, tx, x_dim)[0](jax.random.PRNGKey(seed))


def _init(module: Denoiser, tx, x_dim: int, key) -> TrainState:
    x = jnp.zeros((1, x_dim))
    params = module.init(key, x, jnp.zeros(1), jnp.zeros(1), jnp.zeros(1, bool))
    ema = jax.tree_util.tree_map(jnp.copy, params)  # distinct buffers: the chunk donates its input
    return TrainState(jnp.zeros((), jnp.int32), params, ema, tx.init(params))


@functools.lru_cache(maxsize=32)
def compiled(module: Denoiser, tx, x_dim: int):
    """(jit init(key) -> state, its abstract shape): built once per network and optimiser."""
    init = jax.jit(lambda key: _init(module, tx, x_dim, key))
    return init, jax.eval_shape(init, jax.random.PRNGKey(0))


def make_train_chunk(module: Denoiser, tx, p: Profile, edm: EDMConfig = EDMConfig()):
    """jit(state, x, y, key, n) -> (state, losses (n,)): ``n`` fused training steps (static).

    Cached on what the step depends on, so runs that differ only in sampling settings share it.
    """
    return _train_chunk(module, tx, p.batch_size, p.cond_drop, p.ema_decay, edm)


@functools.lru_cache(maxsize=32)
def _train_chunk(module: Denoiser, tx, batch_size: int, cond_drop: float, ema_decay: float, edm: EDMConfig):

    def one_step(carry, _):
        state, x_all, y_all, key = carry
        k = jax.random.fold_in(key, state.step)
        k_batch, k_null, k_loss = jax.random.split(k, 3)
        idx = jax.random.randint(k_batch, (batch_size,), 0, x_all.shape[0])
        x0, y = x_all[idx], y_all[idx]
        null = jax.random.bernoulli(k_null, cond_drop, (batch_size,))  # m = ∅ w.p. 0.25 (Eq. 8)

        def loss_fn(params):
            den = denoise_fn(module, params, edm.sigma_data)
            return edm_loss(lambda xn, s: den(xn, s, y, null), x0, k_loss, edm)

        loss, grads = jax.value_and_grad(loss_fn)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        t = state.step.astype(jnp.float32)
        decay = jnp.minimum(ema_decay, (1.0 + t) / (10.0 + t))  # EMA with warm-up
        ema = jax.tree_util.tree_map(lambda e, q: decay * e + (1.0 - decay) * q, state.ema, params)
        return (TrainState(state.step + 1, params, ema, opt_state), x_all, y_all, key), loss

    def chunk(state, x_all, y_all, key, n):
        (state, *_), losses = jax.lax.scan(one_step, (state, x_all, y_all, key), None, length=n)
        return state, losses

    return jax.jit(chunk, static_argnums=4, donate_argnums=0)


def fingerprint(x: np.ndarray, y: np.ndarray, p: Profile, seed: int) -> str:
    """What a checkpoint must match to be resumed: the data, the profile and the seed."""
    h = hashlib.sha256()
    for a in (x, y):
        a = np.ascontiguousarray(a, np.float32)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(p.train_key(), sort_keys=True, default=str).encode())
    h.update(str(seed).encode())
    return h.hexdigest()


def save_checkpoint(path, state: TrainState, meta: dict) -> Path:
    from dmc import checkpoint

    return checkpoint.write(path, {"meta": json.dumps(meta, sort_keys=True, default=str),
                                   "state": fser.to_state_dict(jax.device_get(state))}, FORMAT)


def read_checkpoint(path) -> tuple[dict, dict]:
    """(meta, raw state dict) of a checkpoint file; a clear error for anything else."""
    from dmc import checkpoint

    raw = checkpoint.read(path, FORMAT, "diffusion checkpoint",
                          legacy=lambda r: r.get("format") == FORMAT and "state" in r)
    return json.loads(raw["meta"]), raw["state"]


def restore_state(target: TrainState, raw_state: dict) -> TrainState:
    return jax.device_put(fser.from_state_dict(target, raw_state))


def _aligned(n: int, unit: int) -> int:
    return -(-n // unit) * unit


def train(x: np.ndarray, y: np.ndarray, p: Profile, seed: int = 0, checkpoint=None, stop_at: int | None = None,
          quiet: bool = False, extra_meta: dict | None = None) -> tuple[TrainState, Denoiser, np.ndarray]:
    """Train on normalised ``x`` (N, D) with conditions ``y`` (N,); returns (state, module, losses).

    With ``checkpoint`` the state is saved there every ``checkpoint_every`` steps and at the end, and
    an existing checkpoint of the same (data, profile, seed) is resumed. ``stop_at`` ends early at
    that step (rounded up to a chunk), as if the run had been killed just after a checkpoint.
    """
    x = np.asarray(x, np.float32)
    y = np.asarray(y, np.float32).reshape(-1)
    if x.ndim != 2 or len(y) != len(x):
        raise DmcError(f"train: x must be (N, D) and y (N,), got {x.shape} and {y.shape}")
    module = make_module(p, x.shape[1])
    tx = make_optimizer(p)
    init, shape = compiled(module, tx, x.shape[1])
    fp = fingerprint(x, y, p, seed)
    meta = {"fingerprint": fp, "profile": asdict(p), "seed": seed, "x_dim": x.shape[1], **(extra_meta or {})}
    if checkpoint is not None and Path(checkpoint).exists():
        old_meta, raw = read_checkpoint(checkpoint)
        if old_meta.get("fingerprint") != fp:
            raise DmcError(f"{checkpoint}: checkpoint is from different data, profile or seed; "
                           "delete it or choose another path")
        state = restore_state(shape, raw)
    else:
        state = init(jax.random.PRNGKey(seed))

    unit = max(1, p.steps_per_call)
    every = _aligned(max(p.checkpoint_every, 1), unit)
    end = p.train_steps if stop_at is None else min(p.train_steps, _aligned(stop_at, unit))
    chunk = make_train_chunk(module, tx, p)
    key = jax.random.PRNGKey(seed)
    xd, yd = jnp.asarray(x), jnp.asarray(y)
    losses = []
    step = int(state.step)
    with tqdm(total=p.train_steps, initial=step, disable=quiet, desc="diffusion train", unit="step") as bar:
        while step < end:
            n = min(unit, end - step, p.train_steps - step)
            state, l = chunk(state, xd, yd, key, n)
            step += n
            losses.append(np.asarray(l))
            bar.update(n)
            bar.set_postfix(loss=f"{float(losses[-1].mean()):.4f}")
            if checkpoint is not None and (step % every == 0 or step == end):
                save_checkpoint(checkpoint, state, {**meta, "step": step})
    return state, module, (np.concatenate(losses) if losses else np.zeros(0, np.float32))
