"""DmC update throughput per learner variant (docs/fidelity.md's switches), one process, one core.

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        taskset -c 0 .venv/bin/python bench/bench_learner_variants.py [--steps 2000]

Each variant runs the shared loop's jitted scan on random hopper-sized data (1M-row source is not
needed: sampling cost does not depend on it), interleaved over --repeats rounds; medians reported.
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np

from bench_iql import random_batches, steps_per_second  # bench/ is on sys.path when a bench script runs

VARIANTS = {
    "landed (gaussian actor, 1-sample ELBO, filtered rows kept)":
        dict(iql={"actor_loss": "gaussian", "prior": "elbo"}, drop=False),
    "official (mse actor, 10-latent prior, filtered rows dropped)": dict(iql={"actor_loss": "mse"}, drop=True),
    "official, prior_samples=1": dict(iql={"actor_loss": "mse", "prior_samples": 1}, drop=True),
    "official, no prior (lambda 0)": dict(iql={"actor_loss": "mse"}, drop=True, lam=0.0),
}


def bench(variant: dict, steps: int, obs_dim=11, act_dim=3, n=100_000) -> float:
    import jax

    from dmc.agents import CVAE, IQLConfig, Treatment, init_iql, make_update
    from dmc.train.loop import TrainConfig, make_chunk

    lam = variant.get("lam", 0.1)
    cfg = IQLConfig(steps=steps, cvae_lambda=lam, **variant["iql"])
    model = CVAE(act_dim, 750)
    params = model.init(jax.random.PRNGKey(0), np.zeros((1, obs_dim), np.float32), np.zeros((1, act_dim), np.float32),
                        jax.random.PRNGKey(0))
    state = init_iql(jax.random.PRNGKey(1), obs_dim, act_dim, cfg, prior=params if lam > 0 else None)
    src, tar = random_batches(n, obs_dim, act_dim)
    chunk = 500
    run = make_chunk(make_update(cfg, model if lam > 0 else None), Treatment("dmc", drop_filtered=variant["drop"]),
                     TrainConfig(), chunk)
    return steps_per_second(run, state, src, tar, steps, chunk)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rates = {k: [] for k in VARIANTS}
    for _ in range(args.repeats):
        for name, v in VARIANTS.items():
            rates[name].append(bench(v, args.steps))
    base = float(np.median(rates[next(iter(VARIANTS))]))
    out = {"machine": platform.processor() or platform.machine(), "steps": args.steps, "repeats": args.repeats,
           "steps_per_s": {k: float(np.median(r)) for k, r in rates.items()},
           "ratio_to_landed": {k: float(np.median(r)) / base for k, r in rates.items()}}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
