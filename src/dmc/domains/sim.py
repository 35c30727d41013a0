"""Put a simulator into an observed state and step it once.

This is what makes dynamics measurable: the fidelity check of a dataset against a domain and the
oracle dynamics gap of a source transition under the target simulator both use ``one_step``.
The observation of every robot is ``qpos[skip:] ++ qvel`` (Hopper and Walker2d clip the velocities
to [-10, 10]), so the free x (and y, for Ant) position is set to 0.
"""

from __future__ import annotations

import numpy as np

from dmc.domains.env import make_env
from dmc.domains.registry import Domain, get_domain


class Simulator:
    """One unwrapped env of ``domain``, used as a one-step dynamics function."""

    def __init__(self, domain: "str | Domain"):
        self.domain = get_domain(domain)
        self.env = make_env(self.domain)
        self.raw = self.env.unwrapped
        self.raw.reset(seed=0)
        self.nq = self.raw.model.nq
        self.nv = self.raw.model.nv
        self.skip = self.domain.robot.qpos_skip

    def state_from_obs(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = np.asarray(obs, dtype=np.float64)
        n_pos = self.nq - self.skip
        qpos = np.concatenate([np.zeros(self.skip), obs[:n_pos]])
        qvel = obs[n_pos:n_pos + self.nv]
        return qpos, qvel

    def step_from(self, obs, action, qpos=None, qvel=None):
        """(next_obs, reward, terminated) after ``action`` from the state ``obs`` (or qpos/qvel)."""
        if qpos is None or qvel is None:
            qpos, qvel = self.state_from_obs(obs)
        else:
            qpos = np.array(qpos, dtype=np.float64)
            qpos[: self.skip] = 0.0
        self.raw.set_state(qpos, np.asarray(qvel, dtype=np.float64))
        next_obs, reward, terminated, _, _ = self.raw.step(np.asarray(action, dtype=np.float64))
        return next_obs, float(reward), bool(terminated)

    def one_step(self, observations, actions, qpos=None, qvel=None):
        """Batched ``step_from``: arrays of next observations, rewards and terminals."""
        n = len(observations)
        nxt = np.empty((n, self.domain.obs_dim), dtype=np.float64)
        rew = np.empty(n, dtype=np.float64)
        term = np.empty(n, dtype=bool)
        for i in range(n):
            qp = None if qpos is None else qpos[i]
            qv = None if qvel is None else qvel[i]
            nxt[i], rew[i], term[i] = self.step_from(observations[i], actions[i], qp, qv)
        return nxt, rew, term

    def close(self):
        self.env.close()
