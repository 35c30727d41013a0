"""Evaluation in the target simulator: N episodes stepped together, deterministic policy."""

from __future__ import annotations

from typing import Callable

import numpy as np

from dmc.domains import get_domain, make_env, normalized_score

# Episode i of an evaluation starts from ``reset(seed=EVAL_SEED + i)``: the training loop's evaluations
# all use it, so an exported policy evaluated with the same episode count sees the same initial states.
EVAL_SEED = 100_000


def evaluate_policy(domain: str, act: Callable[[np.ndarray], np.ndarray], episodes: int = 10,
                    seed: int = EVAL_SEED, max_episode_steps: int = 1000) -> dict:
    """Return mean/std of the episode returns, the normalized score, the mean episode length and how
    many episodes fell (ended by the environment's termination before ``max_episode_steps``).

    Length and falls say what a score means on a locomotion task: a walker that stands still for the
    whole episode and one that walks and falls can score alike, and a 10-episode mean of returns that
    mix both is noisy. ``act`` maps a batch of observations (n, obs_dim) to actions; all live episodes are batched
    into one call per time step, so a jitted policy costs one dispatch per step, not per env.
    """
    d = get_domain(domain)
    envs = [make_env(d, max_episode_steps) for _ in range(episodes)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]).astype(np.float32)
    alive = np.ones(episodes, bool)
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, int)
    fell = np.zeros(episodes, bool)
    try:
        while alive.any():
            actions = np.asarray(act(obs))
            for i in np.flatnonzero(alive):
                o, r, term, trunc, _ = envs[i].step(actions[i])
                obs[i] = o
                returns[i] += r
                lengths[i] += 1
                fell[i] = bool(term)
                alive[i] = not (term or trunc)
    finally:
        for e in envs:
            e.close()
    mean = float(returns.mean())
    return {"return_mean": mean, "return_std": float(returns.std()),
            "normalized": float(normalized_score(d, mean)),
            "normalized_std": float(normalized_score(d, returns).std()),
            "length_mean": float(lengths.mean()), "falls": int(fell.sum())}


def with_standard_error(ev: dict, episodes: int) -> dict:
    """An evaluation's normalized mean with its standard error over the ``episodes``, and its return,
    length and falls: how a record and bench/eval_noise_report.py state a many-episode score."""
    return {"normalized": ev["normalized"], "se": ev["normalized_std"] / np.sqrt(episodes),
            "return_mean": ev["return_mean"], "length_mean": ev["length_mean"], "falls": ev["falls"]}
