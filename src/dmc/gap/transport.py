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

On one CPU core a 1M-row source takes one to two hours, so ``ot_deviation(resume_dir=...)`` saves
each chunk's d as it is solved and loads the chunks already there: a run stopped mid-way (the end of
a machine handed back, a killed process) goes on from the last finished chunk, on this machine or another one
the folder was copied to.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dmc.data import Transitions
from dmc.errors import DmcError
from dmc.paths import write_npy_atomic, write_text_atomic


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
                 quiet: bool = True, resume_dir: "str | Path | None" = None) -> np.ndarray:
    """d for every source transition (N,), float32; high (near 0) = close to the target data.

    ``resume_dir``: a folder for this (source, target, cfg) alone (the pipeline gives its scores
    stage's folder, keyed by both datasets' sha256). Each solved chunk is written there atomically as
    ``chunk-NNNNN.npy`` and a chunk found there is loaded, not solved again. ``chunks.json`` records
    the sizes and the config, and a folder written for other sizes or another config is refused."""
    from tqdm import tqdm

    x, y = source.sas(), None
    starts = range(0, len(x), cfg.chunk)
    folder = None if resume_dir is None else _resume_folder(Path(resume_dir), len(x), len(target), cfg)
    solve = None
    out = []
    for n, i in enumerate(tqdm(starts, disable=quiet, desc="ot", unit="chunk")):
        rows = min(cfg.chunk, len(x) - i)
        path = None if folder is None else folder / f"chunk-{n:05d}.npy"
        d = _load_chunk(path, rows)
        if d is None:
            if solve is None:
                solve, y = _solver(cfg), jnp.asarray(target.sas())
            d = np.asarray(solve(jnp.asarray(x[i:i + cfg.chunk]), y), np.float32)
            if path is not None:
                write_npy_atomic(path, d)
        out.append(d)
    d = np.concatenate(out).astype(np.float32)
    if not np.all(np.isfinite(d)):
        raise FloatingPointError("OT deviation is not finite; try cost='cosine' or a larger epsilon")
    return d


def _resume_folder(folder: Path, n_source: int, n_target: int, cfg: TransportConfig) -> Path:
    """The resume folder, made if new; refused if it was written for other sizes or another config."""
    want = {"n_source": n_source, "n_target": n_target, **asdict(cfg)}
    meta = folder / "chunks.json"
    if meta.exists():
        try:
            have = json.loads(meta.read_text())
        except ValueError as e:
            raise DmcError(f"{meta}: unreadable ({e}); delete the folder {folder} to start the OT scores anew") from None
        if have != want:
            diff = {k: (have.get(k), v) for k, v in want.items() if have.get(k) != v}
            raise DmcError(f"{meta} was written for another OT problem (key: (there, here) = {diff}); "
                           f"expected a folder of this source, target and config, or an empty one")
    else:
        folder.mkdir(parents=True, exist_ok=True)
        write_text_atomic(meta, json.dumps(want, indent=2))
    return folder


def _load_chunk(path: Path | None, rows: int) -> np.ndarray | None:
    """A saved chunk's d, or None to solve it (absent, or not ``rows`` finite float32 values)."""
    if path is None or not path.exists():
        return None
    try:
        d = np.load(path, allow_pickle=False)
        if d.shape == (rows,) and d.dtype == np.float32 and np.isfinite(d).all():
            return d
    except (ValueError, OSError, EOFError):  # truncated, empty, not an .npy
        pass
    print(f"[ot] {path}: not {rows} finite float32 values; solving the chunk again", file=sys.stderr, flush=True)
    return None
