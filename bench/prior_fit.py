"""How well the target-behaviour CVAE prior (Eq. 11) fits: SPOT's training against the earlier one.

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" taskset -c 1 \\
        .venv/bin/python bench/prior_fit.py --target ../shared/data/otdf/hopper_gravity_0.5_medium.hdf5 \\
        --domain hopper-gravity --source-domain hopper-source --steps 10000,30000 --out results/prior-fit/X.json

The target's last episode is held out. For its states s the prior's log-likelihood (the official
``dataset_prob``, 10 latents, the form the learner regularises with) is measured at the held-out
target actions a_tar and at the bundled source medium policy's actions a_src = tanh(mu_src(s)) at
the same states. A prior that models the target behaviour scores a_tar high and a_src lower: the
"margin" is mean log p(a_tar|s) - mean log p(a_src|s). Each config trains once to its largest step
count and is measured after each count in --steps.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dmc.agents.cvae import CVAE, CVAEConfig, dataset_log_prob, train_cvae
from dmc.behavior.policies import load_policy
from dmc.data import load
from dmc.stamp import stamp

CONFIGS = {
    "earlier (sum loss, raw states)": dict(loss="sum", state_norm=False),
    "SPOT (mean loss, normalised states)": dict(loss="spot", state_norm=True),
}


def split_last_episode(data):
    """(train rows, held-out rows): the held-out rows are the last complete episode."""
    ends = np.flatnonzero(np.asarray(data.terminals, bool) | np.asarray(data.timeouts, bool))
    start = int(ends[-2]) + 1 if len(ends) >= 2 else int(0.8 * len(data))
    idx = np.arange(len(data))
    return idx[:start], idx[start:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--target", required=True)
    ap.add_argument("--domain", required=True)
    ap.add_argument("--source-domain", required=True)
    ap.add_argument("--steps", default="10000,30000")
    ap.add_argument("--hidden", type=int, default=750)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    counts = sorted(int(s) for s in args.steps.split(","))

    data = load(args.target, domain=args.domain)
    train, held = split_last_episode(data)
    obs, act = data.observations, data.actions
    s_held = jnp.asarray(obs[held])
    a_tar = jnp.asarray(act[held])
    a_src = jnp.asarray(load_policy(args.source_domain, "medium")(obs[held], None, deterministic=True))
    print(f"train rows {len(train)}, held-out rows {len(held)}; |a_tar - a_src| mean "
          f"{float(jnp.abs(a_tar - a_src).mean()):.3f}", flush=True)

    rows = []
    for name, fields in CONFIGS.items():
        cfg = CVAEConfig(hidden=args.hidden, steps=counts[-1], **fields)
        model = CVAE(act.shape[1], cfg.hidden)
        t0 = time.time()

        def measure(done, params, name=name, t0=t0):
            if done not in counts:
                return
            key = jax.random.PRNGKey(1)
            lt = float(dataset_log_prob(model, params, s_held, a_tar, key, 10, 0.4).mean())
            ls = float(dataset_log_prob(model, params, s_held, a_src, key, 10, 0.4).mean())
            lr = float(dataset_log_prob(model, params, jnp.asarray(obs[train[:2000]]), jnp.asarray(act[train[:2000]]),
                                        key, 10, 0.4).mean())
            row = {"config": name, **fields, "steps": done, "seconds": round(time.time() - t0, 1),
                   "log_lik_train_target": lr, "log_lik_heldout_target": lt, "log_lik_source_actions": ls,
                   "margin": lt - ls}
            rows.append(row)
            print(json.dumps(row), flush=True)

        train_cvae(jax.random.PRNGKey(args.seed), obs[train], act[train], cfg, on_chunk=measure)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"kind": "prior-fit", "target": Path(args.target).name, "domain": args.domain,
                               "source_policy": f"{args.source_domain}/medium", "held_out_rows": int(len(held)),
                               "hidden": args.hidden, "seed": args.seed, "rows": rows, "stamp": stamp()}, indent=2))


if __name__ == "__main__":
    main()
