"""OTDF's Sinkhorn on one source chunk against the target set: log-domain vs kernel mode.

    .venv/bin/python bench/bench_ot.py --source S.hdf5 --target T.hdf5 [--chunk 10000]

The transport stage solves one such problem per chunk of the source (dmc.gap.transport); this
times one chunk three ways and checks that the deviations d agree.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np


def main() -> None:
    from ott.geometry import costs, geometry, pointcloud
    from ott.problems.linear import linear_problem
    from ott.solvers.linear import sinkhorn
    from scipy.stats import spearmanr

    from dmc.data import load

    ap = argparse.ArgumentParser()
    ap.add_argument("--source", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--chunk", type=int, default=10_000)
    args = ap.parse_args()
    src, tar = load(args.source), load(args.target)
    idx = np.random.default_rng(0).choice(len(src), min(args.chunk, len(src)), replace=False)
    x, y = jnp.asarray(src.sas()[idx]), jnp.asarray(tar.sas())
    cf = costs.Cosine()

    def deviation(out, c):
        return -(out.matrix * c).sum(1) * x.shape[0]

    def log_domain(x, y):  # what dmc.gap.transport does
        geom = pointcloud.PointCloud(x, y, cost_fn=cf, scale_cost="max_cost")
        return deviation(sinkhorn.Sinkhorn(threshold=1e-9, max_iterations=100)(linear_problem.LinearProblem(geom)),
                         cf.all_pairs(x, y))

    def kernel_mode(x, y):
        geom = pointcloud.PointCloud(x, y, cost_fn=cf, scale_cost="max_cost")
        solver = sinkhorn.Sinkhorn(threshold=1e-9, max_iterations=100, lse_mode=False)
        return deviation(solver(linear_problem.LinearProblem(geom)), cf.all_pairs(x, y))

    def kernel_matrix(x, y):
        c = cf.all_pairs(x, y)
        ref = geometry.Geometry(cost_matrix=c, scale_cost="max_cost")
        geom = geometry.Geometry(kernel_matrix=jnp.exp(-ref.cost_matrix / ref.epsilon), epsilon=ref.epsilon)
        solver = sinkhorn.Sinkhorn(threshold=1e-9, max_iterations=100, lse_mode=False)
        return deviation(solver(linear_problem.LinearProblem(geom)), c)

    ref = None
    for f in (log_domain, kernel_mode, kernel_matrix):
        g = jax.jit(f)
        jax.block_until_ready(g(x, y))
        t0 = time.perf_counter()
        d = np.asarray(jax.block_until_ready(g(x, y)))
        dt = time.perf_counter() - t0
        ref = d if ref is None else ref
        print(f"{f.__name__:14s} {dt:7.2f} s  max |d - d_log| {np.abs(d - ref).max():.2e}  "
              f"spearman {spearmanr(d, ref)[0]:.6f}")


if __name__ == "__main__":
    main()
