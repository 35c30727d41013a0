"""The one offline training loop every algorithm uses.

Datasets live on the device; each step samples a source batch (with its scores) and a target
batch inside ``lax.scan``, so a chunk of thousands of steps is one jitted call with no Python in
between. After every chunk the policy is evaluated in the target simulator and the full training
state (parameters, optimiser states, PRNG key) is checkpointed atomically. Rerunning the same call
after a crash resumes from the last checkpoint; on CPU the result is bitwise the one an
uninterrupted run gives, because the chunk boundaries and the key stream are the same.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from dmc.agents.iql import policy_action
from dmc.agents.treatments import Treatment
from dmc.data import Transitions
from dmc.evaluate import evaluate_policy
from dmc.paths import atomic_path, write_text_atomic


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 100_000
    eval_every: int = 5_000  # also the checkpoint interval and the scan length
    eval_episodes: int = 10
    batch_source: int = 128
    batch_target: int = 128
    seed: int = 0


def device_arrays(data: Transitions, scores: np.ndarray | None = None) -> dict:
    out = {"obs": data.observations, "act": data.actions, "rew": data.rewards,
           "nxt": data.next_observations, "done": data.terminals}
    if scores is not None:
        out["w"] = np.asarray(scores, np.float32)
    return {k: jnp.asarray(v) for k, v in out.items()}


def make_chunk(update: Callable, treatment: Treatment, cfg: TrainConfig, length: int):
    """jit(scan) of ``length`` steps: sample, weight the source batch, update."""

    def sample(key, arrays, n):
        idx = jax.random.randint(key, (n,), 0, arrays["obs"].shape[0])
        return {k: v[idx] for k, v in arrays.items()}

    def body(carry, _):
        state, src_all, tar_all = carry
        key, k_src, k_tar = jax.random.split(state["key"], 3)
        state = {**state, "key": key}
        src = treatment.apply(sample(k_src, src_all, cfg.batch_source))
        tar = sample(k_tar, tar_all, cfg.batch_target)
        state, metrics = update(state, src, tar)
        return (state, src_all, tar_all), metrics

    @jax.jit
    def run(state, src_all, tar_all):
        (state, _, _), metrics = jax.lax.scan(body, (state, src_all, tar_all), None, length=length)
        return state, jax.tree.map(jnp.mean, metrics)

    return run


def _save(path: Path, state, curve: list[dict]) -> None:
    blob = {"state": serialization.to_state_dict(jax.device_get(state)), "curve": json.dumps(curve)}
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(serialization.msgpack_serialize(blob))


def _load(path: Path, template):
    blob = serialization.msgpack_restore(path.read_bytes())
    return serialization.from_state_dict(template, blob["state"]), json.loads(blob["curve"])


def train_offline(
    state: dict,
    update: Callable,
    source: Transitions,
    source_scores: np.ndarray,
    target: Transitions,
    eval_domain: str,
    treatment: Treatment,
    cfg: TrainConfig,
    out: "str | Path",
    quiet: bool = False,
    on_eval: Callable[[dict], None] | None = None,
) -> dict:
    """Train from ``state`` (or resume from ``out/checkpoint.msgpack``); return the summary.

    The summary has ``normalized_score: {last, best}`` and the learning ``curve`` (one row per
    evaluation: step, return mean/std, normalized score, mean losses of the chunk). ``on_eval(row)``
    is called with each new row once it is checkpointed (logging; not called for resumed rows).
    """
    from tqdm import tqdm

    if cfg.steps % cfg.eval_every:
        raise ValueError(f"steps ({cfg.steps}) must be a multiple of eval_every ({cfg.eval_every})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.msgpack"
    curve: list[dict] = []
    if ckpt.exists():
        state, curve = _load(ckpt, state)
    write_text_atomic(out / "train_config.json", json.dumps({**asdict(cfg), "treatment": asdict(treatment)}, indent=2))
    src_all = device_arrays(source, source_scores)
    tar_all = device_arrays(target)
    run = make_chunk(update, treatment, cfg, cfg.eval_every)
    act = jax.jit(lambda s, o: policy_action(s, o))
    done = int(state["step"])
    bar = tqdm(total=cfg.steps, initial=done, disable=quiet, desc="train", unit="step")
    t0 = time.time()
    while done < cfg.steps:
        state, metrics = run(state, src_all, tar_all)
        done += cfg.eval_every
        ev = evaluate_policy(eval_domain, lambda o: act(state, o), cfg.eval_episodes)
        curve.append({"step": done, **ev, **{k: float(v) for k, v in metrics.items()},
                      "seconds": time.time() - t0})
        _save(ckpt, state, curve)
        if on_eval is not None:
            on_eval(curve[-1])
        bar.update(cfg.eval_every)
        bar.set_postfix(score=f"{ev['normalized']:.1f}")
    bar.close()
    scores = [row["normalized"] for row in curve]
    return {"normalized_score": {"last": scores[-1], "best": max(scores)}, "curve": curve, "state": state}
