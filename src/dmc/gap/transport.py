"""OTDF's optimal-transport deviation of each source transition from the target data (Lyu et al. 2025).

With u = (s, a, s') and a cosine cost C(u, u') = 1 - cos(u, u'), entropic OT (ott-jax Sinkhorn)
between the source and the target transitions gives a coupling mu*, and

  d(u_t) = - sum_{t'} C(u_t, u_t') mu*_{t, t'}                       (the appendix's OTDF equation)

is high (close to 0) for source transitions that the coupling sends to nearby target ones. As in the
official code the source is processed in chunks (10,000 rows) against the whole target set, the
cost is scaled by its maximum for the solver (``scale_cost="max_cost"``), and Sinkhorn runs at most
100 iterations with threshold 1e-9. One change: each chunk's d is multiplied by the chunk's size, so
that d is the coupling's *conditional* mean cost, comparable across chunks (the official d scales
with 1 / chunk size, which makes the shorter last chunk look farther from the target). Rankings
inside a chunk are unchanged. Features are the raw s ++ a ++ s', as in the official code.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from dmc.data import Transitions


@dataclass(frozen=True)
class TransportConfig:
    cost: str = "cosine"  # or "euclidean"
    chunk: int = 10_000  # source rows per OT problem
    threshold: float = 1e-9
    max_iterations: int = 100
    scale_cost: str = "max_cost"
    epsilon: float | None = None  # None: ott-jax's default (a fraction of the scaled cost's spread)


def _cost_fn(name: str):
    from ott.geometry import costs

    if name == "cosine":
        return costs.Cosine()
    if name == "euclidean":
        return costs.Euclidean()
    raise ValueError(f"unknown OT cost {name!r}; expected 'cosine' or 'euclidean'")


def _solver(cfg: TransportConfig):
    from ott.geometry import pointcloud
    from ott.problems.linear import linear_problem
    from ott.solvers.linear import sinkhorn

    cost_fn = _cost_fn(cfg.cost)
    solver = sinkhorn.Sinkhorn(threshold=cfg.threshold, max_iterations=cfg.max_iterations)

    @jax.jit
    def deviation(x, y):
        geom = pointcloud.PointCloud(x, y, cost_fn=cost_fn, scale_cost=cfg.scale_cost, epsilon=cfg.epsilon)
        out = solver(linear_problem.LinearProblem(geom))
        coupling = out.matrix  # = geom.transport_from_potentials(out.f, out.g)
        cost = cost_fn.all_pairs(x, y)  # the unscaled cost, as the official code uses
        return -(coupling * cost).sum(1) * x.shape[0]  # conditional mean cost per source row, negated

    return deviation


def ot_deviation(source: Transitions, target: Transitions, cfg: TransportConfig = TransportConfig(),
                 quiet: bool = True) -> np.ndarray:
    """d for every source transition (N,), float32; high (near 0) = close to the target data."""
    from tqdm import tqdm

    x, y = source.sas(), jnp.asarray(target.sas())
    solve = _solver(cfg)
    out = []
    for i in tqdm(range(0, len(x), cfg.chunk), disable=quiet, desc="ot", unit="chunk"):
        out.append(np.asarray(solve(jnp.asarray(x[i:i + cfg.chunk]), y)))
    d = np.concatenate(out).astype(np.float32)
    if not np.all(np.isfinite(d)):
        raise FloatingPointError("OT deviation is not finite; try cost='cosine' or a larger epsilon")
    return d
