"""How a policy learned on source data alone does in the source and in the target simulator.

The cpu-profile benchmark shows every learner collapsing to an immediate fall in hopper-gravity by
its last evaluation. This separates the two explanations: a learner that is broken (it also fails
in the source domain) from a domain gap that the source-trained policy does not survive.

    python bench/transfer_check.py --source SOURCE.hdf5 --source-domain hopper-source \
        --target-domain hopper-gravity [--steps 60000] [--every 10000] [--reward-scale iql]

IQL (the shared learner, uniform source treatment, no prior) trains on the source file alone; after
every ``--every`` steps it is evaluated (10 deterministic episodes) in both simulators. One JSON
line per evaluation.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from dmc.agents.iql import iql_reward_scale, policy_action
from dmc.agents.learners import make_learner
from dmc.agents.treatments import Treatment
from dmc.data import load
from dmc.evaluate import evaluate_policy
from dmc.train.loop import TrainConfig, device_arrays, make_chunk


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", required=True)
    ap.add_argument("--source-domain", required=True)
    ap.add_argument("--target-domain", required=True)
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--every", type=int, default=10_000)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--reward-scale", choices=("none", "iql"), default="none")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    src = load(args.source, domain=args.source_domain)
    if args.reward_scale == "iql":
        scale = iql_reward_scale(src)
        src = src.replace(rewards=(src.rewards * scale).astype(np.float32))
        print(json.dumps({"reward_scale": scale}), flush=True)
    state, update = make_learner("iql", jax.random.PRNGKey(args.seed), src.obs_dim, src.action_dim,
                                 steps=args.steps, cvae_lambda=0.0)
    cfg = TrainConfig(steps=args.steps, eval_every=args.every, seed=args.seed)
    run = make_chunk(update, Treatment(kind="uniform"), cfg, cfg.eval_every)
    # both halves of every batch come from the source: there is no target data in this check
    src_all, tar_all = device_arrays(src, np.ones(len(src), np.float32)), device_arrays(src)
    act = jax.jit(policy_action)
    t0 = time.time()
    for i in range(args.steps // args.every):
        state, metrics = run(state, src_all, tar_all)
        rows = {d: evaluate_policy(d, lambda o: act(state, o), args.episodes)
                for d in (args.source_domain, args.target_domain)}
        print(json.dumps({"step": (i + 1) * args.every,
                          **{f"{d}_return": round(r["return_mean"], 1) for d, r in rows.items()},
                          **{f"{d}_normalized": round(r["normalized"], 1) for d, r in rows.items()},
                          "v_mean": round(float(metrics["v_mean"]), 2), "seconds": round(time.time() - t0)}),
              flush=True)


if __name__ == "__main__":
    main()
