"""Diffusion budgets: ``demo`` (minutes on 2 CPU cores), ``cpu`` (one task's share of ≤ 30 min), ``paper``.

A profile is a frozen dataclass; ``get_profile(name, **overrides)`` returns a copy with fields changed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from dmc.errors import DmcError


@dataclass(frozen=True)
class Profile:
    name: str
    # network (SynthER's residual MLP)
    width: int = 256
    blocks: int = 6
    dim_t: int = 128
    fourier_dim: int = 16
    layer_norm: bool = False
    matmul_dtype: str = "float32"  # or "bfloat16" (AMX / tensor cores); parameters stay float32
    # training
    train_steps: int = 3000
    batch_size: int = 256
    lr: float = 3e-4
    weight_decay: float = 0.0  # SynthER's value; AdamW decays kernels only
    adam_b2: float = 0.99  # SynthER's betas (0.9, 0.99)
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    cond_drop: float = 0.25  # p(m = ∅), DmC Eq. 8
    steps_per_call: int = 250  # training steps fused into one jitted lax.scan
    checkpoint_every: int = 5000  # rounded up to a multiple of steps_per_call
    # sampling (EDM Algorithm 2)
    sample_steps: int = 16
    S_churn: float = 0.0
    S_min: float = 0.0
    S_max: float = float("inf")
    S_noise: float = 1.0
    sample_batch: int = 8192
    num_samples: int | None = 50_000  # None: max(N_source, 1M), the paper's rule
    guidance: float = 1.2  # w of Eq. 4 (the official code's value; the paper does not state it)
    kappa: float = 90.0  # y = χ-th percentile of the source scores, χ ~ U[κ, 100]

    def __post_init__(self):
        for name in ("width", "blocks", "dim_t", "fourier_dim", "train_steps", "batch_size", "steps_per_call",
                     "checkpoint_every", "sample_steps", "sample_batch"):
            _check_positive(name, getattr(self, name))
        if self.num_samples is not None:
            _check_positive("num_samples", self.num_samples)
        for name, lo, hi in (("cond_drop", 0.0, 1.0), ("ema_decay", 0.0, 1.0), ("kappa", 0.0, 100.0)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise DmcError(f"diffusion profile field {name} (--set diffusion.{name}=X): expected a value in "
                               f"[{lo:g}, {hi:g}], got {v!r}")
        if not self.lr > 0:
            raise DmcError(f"diffusion profile field lr (--set diffusion.lr=X): expected a value > 0, got {self.lr!r}")
        # finite floats, checked before any training (a nan guidance used to fail only after it)
        for name in ("guidance", "weight_decay", "adam_b2", "grad_clip", "S_churn", "S_min", "S_noise", "lr"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise DmcError(f"diffusion profile field {name} (--set diffusion.{name}=X): expected a finite "
                               f"number, got {v!r}")
        for name, ok, want in (("weight_decay", self.weight_decay >= 0, ">= 0"), ("adam_b2", 0 <= self.adam_b2 < 1,
                               "in [0, 1)"), ("grad_clip", self.grad_clip > 0, "> 0")):
            if not ok:
                raise DmcError(f"diffusion profile field {name} (--set diffusion.{name}=X): expected a value "
                               f"{want}, got {getattr(self, name)!r}")

    def train_key(self) -> dict:
        """The fields a trained model depends on (a checkpoint is reused only if these match)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k in TRAIN_FIELDS}

    def samples_for(self, n_source: int) -> int:
        return max(n_source, 1_000_000) if self.num_samples is None else int(self.num_samples)


def _check_positive(name: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise DmcError(f"diffusion profile field {name} (--set diffusion.{name}=N): expected an integer >= 1, "
                       f"got {v!r}")


TRAIN_FIELDS = ("width", "blocks", "dim_t", "fourier_dim", "layer_norm", "matmul_dtype", "train_steps", "batch_size",
                "lr", "weight_decay", "adam_b2", "grad_clip", "ema_decay", "cond_drop", "steps_per_call")

PROFILES = {
    # demo: the run profile demo's diffusion budget (dmc.experiments.profiles), so that
    # ``train_and_generate(..., profile="demo")`` and ``dx.run(..., "demo")`` train the same model
    "demo": Profile("demo", width=256, train_steps=2000, batch_size=256, sample_steps=16, num_samples=20_000),
    "cpu": Profile("cpu", width=512, train_steps=30_000, batch_size=256, sample_steps=32, num_samples=200_000,
                   checkpoint_every=5000),
    # SynthER's / the official code's budget, Heun-128 with SynthER's churn settings
    "paper": Profile("paper", width=2048, train_steps=100_000, batch_size=1024, sample_steps=128,
                     S_churn=80.0, S_min=0.05, S_max=50.0, S_noise=1.003, num_samples=None,
                     sample_batch=100_000, steps_per_call=1000, checkpoint_every=10_000),
}


def get_profile(profile: "str | Profile" = "demo", **overrides) -> Profile:
    """A profile by name (or as given), with keyword overrides of its fields."""
    if isinstance(profile, Profile):
        p = profile
    else:
        if profile not in PROFILES:
            raise DmcError(f"unknown diffusion profile {profile!r}; expected one of {', '.join(PROFILES)}")
        p = PROFILES[profile]
    fields = {f.name for f in dataclasses.fields(Profile)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise DmcError(f"unknown diffusion profile field(s) {', '.join(bad)}")
    if "matmul_dtype" in overrides and overrides["matmul_dtype"] not in ("float32", "bfloat16"):
        raise DmcError(f"matmul_dtype must be float32 or bfloat16, got {overrides['matmul_dtype']!r}")
    return dataclasses.replace(p, **overrides) if overrides else p


def parse_overrides(items: list[str] | None, prefix: str = "") -> dict:
    """``["width=64", "matmul_dtype=bfloat16"]`` -> typed keyword overrides (for ``--set``); ``prefix``
    (``diffusion.`` under a run profile) is stripped from each key."""
    from dmc.overrides import field_types, parse_value, split_item, unknown_key

    fields = {f.name: f for f in dataclasses.fields(Profile) if f.name != "name"}
    out = {}
    for item in items or []:
        key, val, has_value = split_item(item)
        key = key[len(prefix):] if prefix and key.startswith(prefix) else key
        if not has_value or key not in fields:
            raise unknown_key(item, key, fields, f"{prefix}FIELD")
        out[key] = parse_value(item, key, val, getattr(PROFILES["demo"], key), field_types(Profile)[key])
    return out
