"""Roll a policy out in a domain and record D4RL-style transitions (with qpos/qvel).

A policy is any callable ``policy(obs (n, obs_dim), rng) -> actions (n, action_dim)``; the random
policy samples uniformly in the action bounds. Episodes run in a vector of envs in one process and
are recorded until ``size`` transitions or ``episodes`` episodes are collected.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from dmc.data.transitions import Transitions
from dmc.domains import Domain, get_domain, make_env

Policy = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def random_policy(action_dim: int, low: float = -1.0, high: float = 1.0) -> Policy:
    def act(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low, high, size=(len(obs), action_dim))

    return act


def _columns(rows: list[tuple]) -> tuple[np.ndarray, ...]:
    return tuple(np.array(c, dtype=np.float32) for c in zip(*rows))


def rollout(
    domain: "str | Domain",
    policy: Policy,
    size: int | None = None,
    episodes: int | None = None,
    seed: int = 0,
    max_episode_steps: int = 1000,
    num_envs: int = 1,
    progress: str | None = None,
) -> Transitions:
    """Collect ``size`` transitions or ``episodes`` whole episodes (whichever is given).

    Deterministic in ``seed``: env resets and action noise come from generators seeded by it.
    Each episode's rows are contiguous, in the order the episodes ended. With ``size`` collection
    stops at exactly ``size`` steps; every env's unfinished episode is then kept as one piece whose
    last row is marked a timeout (terminals 0), so no two pieces read as one episode (as D4RL's
    timeouts mark episodes cut by the time limit).

    ``progress``: a progress bar on stderr with this label (a 1M-step source takes minutes); None: none.
    """
    if (size is None) == (episodes is None):
        raise ValueError("give exactly one of size= or episodes=")
    d = get_domain(domain)
    rng = np.random.default_rng(seed)
    envs = [make_env(d, max_episode_steps=max_episode_steps) for _ in range(num_envs)]
    buf: list[list[tuple]] = [[] for _ in envs]
    done_eps: list[tuple[np.ndarray, ...]] = []  # one tuple of column arrays per episode
    obs = np.stack([e.reset(seed=seed * 1000 + i)[0] for i, e in enumerate(envs)])
    n_resets = num_envs
    total = 0
    bar = None
    if progress is not None:
        from tqdm import tqdm

        bar = tqdm(total=size if size is not None else episodes, desc=progress,
                   unit="step" if size is not None else "episode", mininterval=1.0)
    try:
        while True:
            acts = np.asarray(policy(obs, rng), dtype=np.float64)
            for i, env in enumerate(envs):
                raw = env.unwrapped
                qpos, qvel = raw.data.qpos.copy(), raw.data.qvel.copy()
                nxt, rew, term, trunc, _ = env.step(acts[i])
                buf[i].append((obs[i].copy(), acts[i], rew, nxt, term, trunc and not term, qpos, qvel))
                total += 1
                if bar is not None and size is not None:
                    bar.update(1)
                if term or trunc:
                    done_eps.append(_columns(buf[i]))
                    if bar is not None and episodes is not None:
                        bar.update(1)
                    buf[i] = []
                    nxt, _ = env.reset(seed=seed * 1000 + n_resets)
                    n_resets += 1
                obs[i] = nxt
                if size is not None and total >= size:
                    break  # exactly ``size`` steps: the envs after i do not step this round
            if episodes is not None and len(done_eps) >= episodes:
                done_eps = done_eps[:episodes]
                break
            if size is not None and total >= size:
                for b in buf:  # the unfinished episodes: mark each one's last row a timeout
                    if b:
                        b[-1] = b[-1][:5] + (True,) + b[-1][6:]
                        done_eps.append(_columns(b))
                break
    finally:
        for e in envs:
            e.close()
        if bar is not None:
            bar.close()
    cols = [np.concatenate(c) for c in zip(*done_eps)]
    return Transitions(
        observations=cols[0], actions=cols[1], rewards=cols[2], next_observations=cols[3],
        terminals=cols[4], timeouts=cols[5], qpos=cols[6], qvel=cols[7],
        metadata={"domain": d.name, "seed": seed},
    )
