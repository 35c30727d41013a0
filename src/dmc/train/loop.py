"""The one offline training loop every algorithm uses.

Datasets live on the device; each step samples a source batch (with its scores) and a target
batch inside ``lax.scan``, so a chunk of thousands of steps is one jitted call with no Python in
between. After every chunk the policy is evaluated in the target simulator and the full training
state (parameters, optimiser states, PRNG key) is checkpointed atomically. Rerunning the same call
after a crash resumes from the last checkpoint (``dmc.train.checkpoint``); on CPU the result is
bitwise the one an uninterrupted run gives, because the chunk boundaries and the key stream are the same.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from dmc.agents.iql import actor_action
from dmc.agents.state import LearnerState
from dmc.agents.treatments import Treatment
from dmc.data import Transitions
from dmc.errors import DmcError
from dmc.evaluate import evaluate_policy
from dmc.paths import write_text_atomic
from dmc.train import checkpoint


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 100_000
    eval_every: int = 5_000  # also the checkpoint interval and the scan length
    eval_episodes: int = 10
    batch_source: int = 128
    batch_target: int = 128
    seed: int = 0
    # the share of each source batch drawn from the synthetic rows (None: uniform over real ∪ synthetic).
    # The official DmC code adds max(N, 1M) samples to an N-row source buffer, so >= 1/2 of its draws
    # are synthetic; 0.5 reproduces that share without generating 1M samples.
    synthetic_fraction: float | None = None
    # training losses are also reported every this many steps (TensorBoard), as means over the steps
    # between: the chunk's scan returns them, so nothing else changes (see ``log_length``)
    log_every: int = 1000


@dataclass(frozen=True, eq=False)
class TrainResult:
    """What one seed's training gives back (see ``train_offline``).

    ``normalized_score`` is ``{"last", "best"}`` of the curve's evaluations (None without a simulator);
    ``curve`` one row per evaluation; ``state`` the final learner state; ``best_actor`` the actor's
    parameters at the best evaluation and ``best_step`` its step (None without a simulator);
    ``resumed_at`` the step the run resumed from (0: fresh)."""

    normalized_score: dict | None
    curve: list[dict]
    state: LearnerState
    best_actor: Any
    best_step: int | None
    resumed_at: int


def log_length(eval_every: int, log_every: int) -> int:
    """The steps each logged loss averages: the smallest divisor of the chunk (``eval_every``) that is
    at least ``log_every``, so every chunk splits into equal segments (1000 of 5000: 5; of 2500: 1250)."""
    if isinstance(log_every, bool) or not isinstance(log_every, int) or log_every < 1:
        raise DmcError(f"log_every (--log-every N): expected an integer >= 1, got {log_every!r}")
    return next(d for d in range(min(log_every, eval_every), eval_every + 1) if eval_every % d == 0)


def _host_arrays(data: Transitions, scores: np.ndarray | None, n_real: int | None = None) -> dict:
    """The arrays a batch is drawn from; with ``n_real`` the rows from there on are synthetic and
    carry ``syn`` = 1 (for the synthetic-share diagnostics and ``synthetic_fraction``)."""
    out = {"obs": data.observations, "act": data.actions, "rew": data.rewards,
           "nxt": data.next_observations, "done": data.terminals}
    if scores is not None:
        out["w"] = np.asarray(scores, np.float32)
    if n_real is not None:
        out["syn"] = (np.arange(len(data)) >= n_real).astype(np.float32)
    return out


def device_arrays(data: Transitions, scores: np.ndarray | None = None, n_real: int | None = None) -> dict:
    return {k: jnp.asarray(v) for k, v in _host_arrays(data, scores, n_real).items()}


def sample_indices(key, n_rows: int, batch: int, n_real: int | None = None, synthetic_fraction: float | None = None):
    """Row indices of one batch: uniform over all rows, or with ``synthetic_fraction`` f each row drawn
    from the synthetic rows [n_real, n_rows) with probability f and from the real rows otherwise."""
    if synthetic_fraction is None or n_real is None or n_real >= n_rows:
        return jax.random.randint(key, (batch,), 0, n_rows)
    k_u, k_real, k_syn = jax.random.split(key, 3)
    real = jax.random.randint(k_real, (batch,), 0, n_real)
    syn = jax.random.randint(k_syn, (batch,), n_real, n_rows)
    return jnp.where(jax.random.uniform(k_u, (batch,)) < synthetic_fraction, syn, real)


def make_chunk(update: Callable, treatment: Treatment, cfg: TrainConfig, length: int, seed_axes=None,
               n_real: int | None = None, segments: int = 1):
    """jit(scan) of ``length`` steps: sample, weight the source batch, update; returns (state, the
    metrics' means over the chunk).

    With ``seed_axes = (src_axes, tar_axes)`` (dicts of 0 or None per array) the chunk is vmapped over
    a leading seed axis of the state and of the arrays marked 0: several seeds in one call. ``n_real``:
    the source rows before it are real, the rest synthetic (``cfg.synthetic_fraction``). ``segments``
    > 1 also returns the means over each of that many equal runs of steps (the logged losses), taken
    from the same per-step metrics the scan stacks: the state and the chunk's means are unchanged.
    """

    def sample(key, arrays, n, real=None, frac=None):
        idx = sample_indices(key, arrays["obs"].shape[0], n, real, frac)
        return {k: v[idx] for k, v in arrays.items()}

    def body(carry, _):
        state, src_all, tar_all = carry
        key, k_src, k_tar = jax.random.split(state.key, 3)
        state = state.replace(key=key)
        src = treatment.apply(sample(k_src, src_all, cfg.batch_source, n_real, cfg.synthetic_fraction))
        tar = sample(k_tar, tar_all, cfg.batch_target)
        state, metrics = update(state, src, tar)
        return (state, src_all, tar_all), metrics

    def run(state, src_all, tar_all):
        (state, _, _), metrics = jax.lax.scan(body, (state, src_all, tar_all), None, length=length)
        if segments == 1:
            return state, jax.tree.map(jnp.mean, metrics)
        parts = jax.tree.map(lambda x: x.reshape(segments, -1).mean(axis=1), metrics)
        return state, jax.tree.map(jnp.mean, metrics), parts

    if seed_axes is not None:
        run = jax.vmap(run, in_axes=(0, *seed_axes))
    return jax.jit(run)


def stack_states(states: list[LearnerState]) -> LearnerState:
    """The seeds' states as one pytree with a leading seed axis on every leaf. The first state's
    structure is used: each seed's TrainStates hold their own (equal) optimiser closures, which
    tree_map would reject as different static data."""
    treedef = jax.tree.structure(states[0])
    leaves = [jax.tree.leaves(s) for s in states]
    if any(len(lv) != len(leaves[0]) for lv in leaves):
        raise ValueError("the seeds' learner states differ in structure: vmapped seeds need one learner config")
    return jax.tree.unflatten(treedef, [jnp.stack(xs) for xs in zip(*leaves)])


def seed_arrays(datasets: list[Transitions], scores: list | None = None,
                n_real: int | None = None) -> tuple[dict, dict]:
    """The device arrays of several seeds' datasets and their vmap axes: an array that every seed
    shares (the real source data, the target data) is held once (axis None), the others (synthetic
    samples, seed-dependent scores) are stacked on a leading seed axis (axis 0)."""
    per = [_host_arrays(d, None if scores is None else s, n_real)
           for d, s in zip(datasets, scores or [None] * len(datasets))]
    arrays, axes = {}, {}
    for k in per[0]:
        first = per[0][k]
        shared = all(p[k] is first or (p[k].shape == first.shape and np.array_equal(p[k], first)) for p in per[1:])
        if not shared and any(p[k].shape != first.shape for p in per[1:]):
            raise ValueError(f"the seeds' datasets differ in size ({[p[k].shape for p in per]} for {k!r}): "
                             "vmapped seeds need equal-sized training sets")
        arrays[k] = jnp.asarray(first) if shared else jnp.asarray(np.stack([p[k] for p in per]))
        axes[k] = None if shared else 0
    return arrays, axes


def action_probe(data: Transitions, n_real: int | None = None, size: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """A fixed sample of (observations, actions) of ``data``'s real rows (the first ``n_real``)."""
    m = len(data) if n_real is None else n_real
    idx = np.random.default_rng(0).choice(m, size=min(size, m), replace=False)
    return data.observations[idx], data.actions[idx]


def probe_mse(probe: tuple[np.ndarray, np.ndarray], act: Callable) -> float:
    """Mean over rows of ||pi(s) - a||^2: how far the policy acts from the data's behaviour there
    (on the target data, an offline measure that needs no simulator)."""
    obs, actions = probe
    return float(((np.asarray(act(obs)) - actions) ** 2).sum(-1).mean())


def check_finite(metrics: dict, actor_params, step: int, seed_index: int | None = None) -> None:
    """Stop a diverged run at its evaluation, before its checkpoint is saved or anything exported: a
    non-finite loss (or actor parameter) would otherwise train on to a plausible-looking record."""
    bad = [k for k in sorted(metrics, key=lambda k: (not k.endswith("_loss"), k)) if not np.isfinite(metrics[k])]
    if not bad and all(bool(jnp.isfinite(x).all()) for x in jax.tree.leaves(actor_params)):
        return
    what = f"{bad[0]} is {metrics[bad[0]]}" if bad else "the actor's parameters are not finite"
    where = "" if seed_index is None else f" (seed index {seed_index})"
    raise DmcError(f"training diverged{where}: {what} in the chunk ending at step "
                   f"{step}; nothing was exported and the last good checkpoint is kept. Check the data's rewards "
                   f"and the learning rates (--set learner.lr=...)")


def loss_points(parts: dict | None, means: dict, seed_index: int | None, done: int, seg_len: int) -> list:
    """``[(step, {metric: value})]`` of one seed's chunk ending at ``done``: its segments' means, or,
    with one segment, the chunk's ``means`` themselves."""
    if parts is None:
        return [(done, means)]
    per = {k: np.asarray(v if seed_index is None else v[seed_index]) for k, v in parts.items()}
    k = len(next(iter(per.values())))
    return [(done - (k - 1 - j) * seg_len, {name: float(v[j]) for name, v in per.items()}) for j in range(k)]


def train_offline(
    state: LearnerState,
    update: Callable,
    source: Transitions,
    source_scores: np.ndarray,
    target: Transitions,
    eval_domain: str | None,
    treatment: Treatment,
    cfg: TrainConfig,
    out: "str | Path",
    quiet: bool = False,
    on_eval: Callable[[dict], None] | None = None,
    source_domain: str | None = None,
    n_real: int | None = None,
    obs_norm: Callable[[np.ndarray], np.ndarray] | None = None,
    on_losses: Callable[[list[tuple[int, dict]]], None] | None = None,
) -> TrainResult:
    """Train from ``state`` (or resume from ``out/checkpoint.msgpack``); return the ``TrainResult``.

    It has ``normalized_score: {last, best}`` and the learning ``curve`` (one row per
    evaluation: step, return mean/std, normalized score, mean losses and batch diagnostics of the
    chunk; with ``source_domain`` also the return there, ``source_return_mean``/``source_normalized``,
    which says whether a collapse in the target is the shift or instability). ``on_eval(row)`` is
    called with each new row once it is checkpointed (logging; not called for resumed rows), and
    ``on_losses(points)`` just before it with the chunk's training metrics every ``cfg.log_every`` steps,
    ``[(step, {metric: mean since the previous point}), ...]``.
    ``n_real``: rows of ``source`` from there on are synthetic. ``eval_domain`` None (data with no
    simulator): nothing is evaluated, the rows hold the offline diagnostics (the chunk's Q/V means, the
    action error on the target and source data), ``normalized_score`` and ``best_step`` are None. ``obs_norm``: the data's observations
    are normalised with it, so the simulator's observations are too before the actor sees them.

    ``best_actor`` is the actor's parameters (NumPy) at the evaluation with the highest normalized
    score, ``best_step`` that evaluation's step (the first one on a tie); ``state`` is the final state.
    ``resumed_at`` is the step the
    checkpoint held (0 for a fresh run); each row's ``seconds`` is the training time up to it, summed
    over every process that trained the run.
    """
    return train_offline_seeds([state], update, [source], [source_scores], [target], eval_domain, treatment, cfg,
                               out, quiet, None if on_eval is None else [on_eval], source_domain, n_real,
                               None if obs_norm is None else [obs_norm],
                               None if on_losses is None else [on_losses])[0]


def train_offline_seeds(
    states: list[LearnerState],
    update: Callable,
    sources: list[Transitions],
    source_scores: list[np.ndarray],
    targets: list[Transitions],
    eval_domain: str,
    treatment: Treatment,
    cfg: TrainConfig,
    out: "str | Path",
    quiet: bool = False,
    on_evals: list[Callable[[dict], None]] | None = None,
    source_domain: str | None = None,
    n_real: int | None = None,
    obs_norms: list | None = None,
    on_losses: list[Callable[[list[tuple[int, dict]]], None]] | None = None,
) -> list[TrainResult]:
    """``train_offline`` for several seeds at once, their updates vmapped in one jitted call.

    ``states[i]`` trains on ``sources[i]``/``targets[i]``; one ``TrainResult`` per seed comes back. The seeds
    share one checkpoint, ``out/checkpoint.msgpack`` (the stacked state), written atomically after
    every chunk, so a killed run resumes all seeds at the same step. With one seed nothing is vmapped
    and this is exactly ``train_offline``.
    """
    from tqdm import tqdm

    n = len(states)
    if not (len(sources) == len(source_scores) == len(targets) == n) or n == 0:
        raise ValueError(f"need one source, score array and target per state; got {len(states)} states, "
                         f"{len(sources)} sources, {len(source_scores)} score arrays, {len(targets)} targets")
    if cfg.steps % cfg.eval_every:
        raise ValueError(f"steps ({cfg.steps}) must be a multiple of eval_every ({cfg.eval_every})")
    vmapped = n > 1
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.msgpack"
    state = stack_states(states) if vmapped else states[0]
    curves: list[list[dict]] = [[] for _ in range(n)]
    best: list[dict | None] = [None] * n  # per seed: the actor of the best evaluation so far
    if ckpt.exists():
        try:
            state, curves, best = checkpoint.load(ckpt, state, vmapped)
        except DmcError as e:
            print(f"[train] {e}; starting the training over from step 0", file=sys.stderr, flush=True)
            ckpt.unlink()
    best_score = [-np.inf if b is None else b["normalized"] for b in best]  # what a new evaluation must beat
    write_text_atomic(out / "train_config.json", json.dumps({**asdict(cfg), "treatment": asdict(treatment),
                                                             "vmapped_seeds": n}, indent=2))
    seg_len = log_length(cfg.eval_every, cfg.log_every)
    segments = cfg.eval_every // seg_len if on_losses else 1
    if vmapped:
        (src_all, src_axes), (tar_all, tar_axes) = seed_arrays(sources, source_scores, n_real), seed_arrays(targets)
        run = make_chunk(update, treatment, cfg, cfg.eval_every, seed_axes=(src_axes, tar_axes), n_real=n_real,
                         segments=segments)
    else:
        src_all, tar_all = device_arrays(sources[0], source_scores[0], n_real), device_arrays(targets[0])
        run = make_chunk(update, treatment, cfg, cfg.eval_every, n_real=n_real, segments=segments)
    act = jax.jit(actor_action)
    probes = [action_probe(targets[i]) for i in range(n)]
    src_probe = action_probe(sources[0], n_real)
    done = resumed_at = int(np.max(state.step))
    bar = tqdm(total=cfg.steps, initial=done, disable=quiet, desc="train" if n == 1 else f"train x{n} seeds",
               unit="step")
    # a row's "seconds" is the training time up to it, summed over the processes a resumed run ran in
    before = [c[-1].get("seconds", 0.0) if c else 0.0 for c in curves]
    t0 = time.time()
    while done < cfg.steps:
        state, metrics, *parts = run(state, src_all, tar_all)
        done += cfg.eval_every
        rows, chunk_means = [], []
        for i in range(n):
            s_i = jax.tree.map(lambda x: x[i], state.actor) if vmapped else state.actor  # seed i's actor
            m_i = {k: float(v[i] if vmapped else v) for k, v in metrics.items()}
            chunk_means.append(m_i)
            check_finite(m_i, s_i.params, done, None if n == 1 else i)
            norm = (obs_norms[i] if obs_norms else None) or (lambda o: o)  # env observations -> the data's scale
            ev = {} if eval_domain is None else evaluate_policy(eval_domain, lambda o: act(s_i, norm(o)),
                                                               cfg.eval_episodes)
            if source_domain is not None:
                ev_src = evaluate_policy(source_domain, lambda o: act(s_i, norm(o)), cfg.eval_episodes)
                ev.update({f"source_{k}": v for k, v in ev_src.items()})
            ev["target_action_mse"] = probe_mse(probes[i], lambda o: act(s_i, o))
            ev["source_action_mse"] = probe_mse(src_probe, lambda o: act(s_i, o))
            rows.append({"step": done, **ev, **m_i, "seconds": before[i] + time.time() - t0})
            curves[i].append(rows[-1])
            if eval_domain is not None and ev["normalized"] > best_score[i]:  # ties keep the earlier actor
                best_score[i] = ev["normalized"]
                best[i] = {"step": done, "normalized": ev["normalized"], "actor": jax.device_get(s_i.params)}
        checkpoint.save(ckpt, state, curves, vmapped, best)
        for i, row in enumerate(rows):
            if on_losses is not None:
                on_losses[i](loss_points(parts[0] if parts else None, chunk_means[i], i if vmapped else None, done,
                                         seg_len))
            if on_evals is not None:
                on_evals[i](row)
        bar.update(cfg.eval_every)
        if eval_domain is None:
            bar.set_postfix(target_mse=" ".join(f"{r['target_action_mse']:.3f}" for r in rows))
        else:
            bar.set_postfix(score=" ".join(f"{r['normalized']:.1f}" for r in rows))
    bar.close()
    results = []
    for i in range(n):
        s_i = jax.tree.map(lambda x: x[i], state) if vmapped else state
        if eval_domain is None:  # no simulator: nothing to score, no best actor
            results.append(TrainResult(None, curves[i], s_i, None, None, resumed_at))
            continue
        scores = [row["normalized"] for row in curves[i]]
        best_step = next(row["step"] for row in curves[i] if row["normalized"] == max(scores))
        results.append(TrainResult({"last": scores[-1], "best": max(scores)}, curves[i], s_i,
                                   None if best[i] is None else best[i]["actor"], best_step, resumed_at))
    return results
