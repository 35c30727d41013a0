"""Guided generation of source transitions close to the target domain (DmC Sec. 5.2).

``train_and_generate(source, scores)`` fits the denoiser on the source data with the k-NN scores
w_k as the condition y, then samples with y set to the χ-th percentile of the source scores,
χ ~ U[κ, 100], κ = 90, under classifier-free guidance (Eq. 4).
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import flax.serialization as fser
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dmc.data import Transitions
from dmc.diffusion.denoiser import Denoiser, denoise_fn
from dmc.diffusion.edm import Churn, EDMConfig, guided, heun_sample
from dmc.diffusion.normalize import Layout, Normalizer, pack, unpack
from dmc.diffusion.profiles import Profile, get_profile
from dmc.diffusion.train import compiled, make_module, make_optimizer, train
from dmc.errors import DmcError

MODEL_FORMAT = "dmc.diffusion.model/1"


@dataclass(frozen=True, eq=False)
class DiffusionModel:
    """A trained denoiser (EMA weights) with what sampling needs: profile, layout, normaliser."""

    profile: Profile
    layout: Layout
    normalizer: Normalizer
    params: Any
    seed: int = 0

    @property
    def module(self) -> Denoiser:
        return make_module(self.profile, self.layout.x_dim)

    def save(self, path) -> Path:
        from dmc import checkpoint

        return checkpoint.write(path, {
            "meta": json.dumps({"profile": asdict(self.profile), "layout": asdict(self.layout), "seed": self.seed},
                               default=str),
            "normalizer": self.normalizer.to_dict(),
            "params": fser.to_state_dict(jax.device_get(self.params)),
        }, MODEL_FORMAT)

    @classmethod
    def load(cls, path) -> "DiffusionModel":
        from dmc import checkpoint

        raw = checkpoint.read(path, MODEL_FORMAT, "diffusion model",
                              legacy=lambda r: r.get("format") == MODEL_FORMAT and "params" in r)
        meta = json.loads(raw["meta"])
        prof = meta["profile"]
        prof["S_max"] = float(prof["S_max"])
        profile, layout = Profile(**prof), Layout(**meta["layout"])
        module = make_module(profile, layout.x_dim)
        target = compiled(module, make_optimizer(profile), layout.x_dim)[1].params  # shapes only
        params = jax.device_put(fser.from_state_dict(target, raw["params"]))
        return cls(profile, layout, Normalizer.from_dict(raw["normalizer"]), params, int(meta.get("seed", 0)))


def check_scores(scores, n: int, name: str = "scores") -> np.ndarray:
    scores = np.asarray(scores, np.float32).reshape(-1) if np.ndim(scores) <= 1 else np.asarray(scores)
    if scores.ndim != 1:
        raise DmcError(f"{name}: expected a 1-D array of scores, got shape {scores.shape}")
    if len(scores) != n:
        raise DmcError(f"{name}: {len(scores)} scores for {n} source transitions; they must match one to one")
    if not np.all(np.isfinite(scores)):
        raise DmcError(f"{name}: non-finite score at row {int(np.argmax(~np.isfinite(scores)))}")
    return scores


def fit(source: Transitions, scores, profile: "str | Profile" = "demo", seed: int = 0, checkpoint=None,
        quiet: bool = False, stop_at: int | None = None, **overrides) -> DiffusionModel:
    """Train the score-conditioned denoiser on ``source`` (DmC Eq. 8); resumes from ``checkpoint``."""
    p = get_profile(profile, **overrides)
    scores = check_scores(scores, len(source))
    layout = Layout(source.obs_dim, source.action_dim)
    x = pack(source)
    norm = Normalizer.fit(x, scores)
    state, _, _ = train(norm.normalize(x), norm.normalize_y(scores), p, seed=seed, checkpoint=checkpoint,
                        stop_at=stop_at, quiet=quiet)
    return DiffusionModel(p, layout, norm, state.ema, seed)


def condition_values(scores: np.ndarray, n: int, kappa: float = 90.0, seed: int = 0) -> np.ndarray:
    """y = the χ-th percentile of the source scores with χ ~ U[κ, 100] (Sec. 5.2)."""
    chi = np.random.default_rng(seed).uniform(kappa, 100.0, n)
    return np.percentile(np.asarray(scores, np.float64), chi).astype(np.float32)


def make_sampler(module: Denoiser, p: Profile, guidance: float, steps: int | None = None):
    """jit(params, key, y (B,)) -> x (B, D) in normalised space: Heun (EDM Alg. 2) on guided D (Eq. 4).

    Cached on (network, churn, guidance, steps), so repeated calls compile once.
    """
    churn = Churn(p.S_churn, p.S_min, p.S_max, p.S_noise)
    return _sampler(module, churn, float(guidance), int(steps or p.sample_steps))


@functools.lru_cache(maxsize=32)
def _sampler(module: Denoiser, churn: Churn, guidance: float, steps: int):
    def run(params, key, y):
        den = guided(denoise_fn(module, params), y, guidance)
        return heun_sample(den, key, (y.shape[0], module.out_dim), steps, EDMConfig(), churn)

    return jax.jit(run)


def sample_normalized(module: Denoiser, params, y: np.ndarray, p: Profile, guidance: float, seed: int = 0,
                      steps: int | None = None, batch: int | None = None, quiet: bool = True) -> np.ndarray:
    """Samples for conditions ``y`` (already normalised), in batches of a fixed size (one compile).

    Batch ``i`` draws its noise from ``fold_in(key(seed), i)``: the same seed gives the same noise
    whatever y is, so two calls that differ only in y differ only through the condition.
    """
    y = np.asarray(y, np.float32).reshape(-1)
    n = len(y)
    batch = int(min(batch or p.sample_batch, max(n, 1)))
    run = make_sampler(module, p, float(guidance), steps)
    key = jax.random.PRNGKey(seed)
    out = np.empty((n, module.out_dim), np.float32)
    with tqdm(total=n, disable=quiet, desc="diffusion sample", unit="sample") as bar:
        for i, start in enumerate(range(0, n, batch)):
            yb = y[start:start + batch]
            m = len(yb)
            if m < batch:  # pad the last batch to the compiled size
                yb = np.concatenate([yb, np.full(batch - m, yb[-1], np.float32)])
            out[start:start + m] = np.asarray(run(params, jax.random.fold_in(key, i), jnp.asarray(yb)))[:m]
            bar.update(m)
    return out


def generate(model: DiffusionModel, scores, n: int | None = None, guidance: float | None = None, seed: int = 0,
             kappa: float | None = None, action_bounds=(-1.0, 1.0), quiet: bool = False,
             y: np.ndarray | None = None, steps: int | None = None) -> tuple[Transitions, np.ndarray]:
    """Synthetic transitions and their condition values y (saved as their scores).

    ``scores`` are the source scores the percentiles come from; pass ``y`` to set conditions directly.
    ``guidance`` 0 samples unconditionally (y is then drawn and returned but not used). ``steps``
    overrides the profile's Heun steps (the sampler-budget measurements).
    """
    p = model.profile
    w = p.guidance if guidance is None else float(guidance)
    k = p.kappa if kappa is None else float(kappa)
    if y is None:
        n = p.samples_for(len(scores)) if n is None else int(n)
        y = condition_values(scores, n, k, seed)
    y = np.asarray(y, np.float32).reshape(-1)
    xn = sample_normalized(model.module, model.params, model.normalizer.normalize_y(y), p, w, seed=seed,
                           steps=steps, quiet=quiet)
    x = model.normalizer.unnormalize(xn)
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        raise DmcError(f"diffusion sampling produced {int(bad.sum())} non-finite samples; "
                       "the model diverged (try a lower lr or more training)")
    meta = {"synthetic": 1, "generator": "dmc.diffusion", "profile": p.name, "guidance": w, "kappa": k,
            "seed": seed, "sample_steps": int(steps or p.sample_steps)}
    return unpack(x, model.layout, action_bounds, metadata=meta), y


def train_and_generate(source: Transitions, scores, profile: "str | Profile" = "demo", seed: int = 0, *,
                       guidance: float | None = None, num_samples: int | None = None, action_bounds=(-1.0, 1.0),
                       checkpoint=None, quiet: bool = False, **overrides) -> tuple[Transitions, np.ndarray]:
    """Fit the guided diffusion on (source, scores) and sample from it (DmC stage 2).

    Returns (synthetic transitions, their scores = the condition y each was sampled with).
    ``overrides`` change profile fields (e.g. ``train_steps=500, width=128``).
    """
    model = fit(source, scores, profile, seed=seed, checkpoint=checkpoint, quiet=quiet, **overrides)
    return generate(model, scores, n=num_samples, guidance=guidance, seed=seed, action_bounds=action_bounds,
                    quiet=quiet)
