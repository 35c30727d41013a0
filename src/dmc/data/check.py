"""Environment fidelity: does a dataset's dynamics match a domain's simulator?

For each transition (or a sample), set the simulator to the observed state, apply the action and
compare with the recorded next observation. A dataset collected in domain D should have a much
smaller one-step error under D than under D's source domain.
"""

from __future__ import annotations

import numpy as np

from dmc.data.load import check_domain
from dmc.data.transitions import Transitions
from dmc.domains import Domain, Simulator, get_domain
from dmc.errors import DmcError


def simulate(data: Transitions, domain: "str | Domain", index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s' and r of ``domain``'s simulator from the rows ``index`` of ``data`` (their qpos/qvel where kept)."""
    sim = Simulator(domain)
    try:
        qpos = None if data.qpos is None else data.qpos[index]
        qvel = None if data.qvel is None else data.qvel[index]
        pred, rew, _ = sim.one_step(data.observations[index], data.actions[index], qpos, qvel)
    finally:
        sim.close()
    return pred, rew


def one_step_errors(data: Transitions, domain: "str | Domain", index: np.ndarray) -> np.ndarray:
    """Per-transition mean absolute error |sim(s, a) - s'| under ``domain``."""
    return np.abs(simulate(data, domain, index)[0] - data.next_observations[index]).mean(axis=1)


def fidelity(data: Transitions, domain: "str | Domain", sample: int | None = 5000, seed: int = 0) -> dict:
    """Median one-step MAE under ``domain`` and under its source domain (JSON-ready)."""
    d = get_domain(domain)
    if sample is not None and sample < 1:
        raise DmcError(f"sample {sample}: expected an integer >= 1 (or None for every transition)")
    data = check_domain(data, d)
    n = len(data)
    rng = np.random.default_rng(seed)
    index = np.arange(n) if sample is None or sample >= n else np.sort(rng.choice(n, sample, replace=False))
    target = one_step_errors(data, d, index)
    source = one_step_errors(data, d.source, index)
    return {
        "file": data.origin,
        "domain": d.name,
        "source_domain": d.source.name,
        "n": int(len(index)),
        "target_error": float(np.median(target)),
        "source_error": float(np.median(source)),
        "ratio": float(np.median(target) / max(np.median(source), 1e-12)),
    }
