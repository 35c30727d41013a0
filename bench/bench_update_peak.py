"""How close the learner update is to the core's fp32 limit: FLOPs per update, counted from the
network shapes, against a matmul microbenchmark of the same shapes.

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        taskset -c 1 .venv/bin/python bench/bench_update_peak.py [--steps 2000]

The update is the protocol's (the paper's Gaussian actor, 1-latent official prior at a policy sample,
the top-50% drop: 64 kept source rows + 128 target rows; hopper widths 11 / 3). The FLOP count is
2 x the multiply-adds of every dense layer a step runs, forward and backward (backward = 2 x forward
where weights get gradients, 1 x where only the input does: the prior). The peak is the best rate
XLA reaches on the same matmul shapes, each a jitted loop of 200 products on one core.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np


def dense_macs(widths: list[int], rows: int) -> int:
    return rows * sum(a * b for a, b in zip(widths[:-1], widths[1:]))


def update_flops(obs: int, act: int, rows: int, prior: bool, hidden: int = 256, cvae: int = 750) -> dict:
    """FLOPs of one IQL(+prior) update on ``rows`` batch rows, by part."""
    q = 2 * dense_macs([obs + act, hidden, hidden, 1], rows)  # twin heads
    v = dense_macs([obs, hidden, hidden, 1], rows)
    pi = dense_macs([obs, hidden, hidden, 2 * act], rows)
    latent = 2 * act
    enc = dense_macs([obs + act, cvae, cvae, 2 * latent], rows)
    dec = dense_macs([obs + latent, cvae, cvae, act], rows)
    parts = {"q_target": q, "v": 3 * v, "v_next": v, "q": 3 * q, "actor": 3 * pi,
             "prior": 2 * (enc + dec) if prior else 0}
    return {k: 2 * m for k, m in parts.items()}


def matmul_peak(shapes: list[tuple[int, int, int]], reps: int = 200) -> dict:
    import jax
    import jax.numpy as jnp

    out = {}
    for m, k, n in shapes:
        a = jnp.ones((m, k), jnp.float32) * 0.01
        b = jnp.ones((k, n), jnp.float32) * 0.01

        @jax.jit
        def loop(a, b):
            def body(c, _):  # each product depends on the last (else XLA hoists it out of the loop)
                return ((a + c) @ b).mean() * 1e-3, None
            return jax.lax.scan(body, jnp.zeros(()), None, length=reps)[0]

        loop(a, b).block_until_ready()
        best = 0.0
        for _ in range(5):
            t0 = time.perf_counter()
            loop(a, b).block_until_ready()
            best = max(best, 2 * m * k * n * reps / (time.perf_counter() - t0))
        out[f"{m}x{k}x{n}"] = best / 1e9
    return out


def update_rate(prior: bool, steps: int) -> float:
    import jax

    from bench_iql import random_batches, steps_per_second  # bench/ is on sys.path when a bench script runs
    from dmc.agents import CVAE, IQLConfig, Treatment, init_iql, make_update
    from dmc.train.loop import TrainConfig, make_chunk

    cfg = IQLConfig(steps=steps, cvae_lambda=0.1 if prior else 0.0, prior_samples=1)
    model = CVAE(3, 750) if prior else None
    params = model.init(jax.random.PRNGKey(0), np.zeros((1, 11), np.float32), np.zeros((1, 3), np.float32),
                        jax.random.PRNGKey(0)) if prior else None
    state = init_iql(jax.random.PRNGKey(1), 11, 3, cfg, prior=params)
    src, tar = random_batches(100_000, 11, 3)
    chunk = 500
    run = make_chunk(make_update(cfg, model), Treatment("dmc"), TrainConfig(), chunk)
    return steps_per_second(run, state, src, tar, steps, chunk)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    rows = 64 + 128
    peak = matmul_peak([(rows, 256, 256), (rows, 750, 750), (rows, 17, 750)])
    result = {"machine": platform.processor() or platform.machine(), "rows": rows, "matmul_gflops": peak}
    for name, prior in (("iql", False), ("dmc", True)):
        flops = update_flops(11, 3, rows, prior)
        rate = update_rate(prior, args.steps)
        achieved = sum(flops.values()) * rate / 1e9
        result[name] = {"gflop_per_update": sum(flops.values()) / 1e9, "by_part": flops, "steps_per_s": rate,
                        "achieved_gflops": achieved, "share_of_best_matmul": achieved / max(peak.values())}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
