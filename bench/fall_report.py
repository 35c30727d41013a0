"""Why a policy falls at once in the target simulator: where its actions leave the target data's.

For each run folder (its training checkpoint), roll its deterministic policy from the evaluation's
initial states and report the episode lengths, returns, the torso angle and forward velocity along
the first steps, and the policy's action error ||pi(s) - a||^2 on the target data's own states,
by time within the episode. With the target data's own torso-angle margin to the simulator's
termination bound, this says whether a fall is the policy leaving the target behaviour at the
few states where the target behaviour itself passes close to the bound.

    .venv/bin/python bench/fall_report.py --domain hopper-kinematic \\
        --target ../shared/data/otdf/hopper_kinematic_medium.hdf5 runs/A runs/B [--out results/diagnosis/X.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

BINS = ((0, 30), (30, 50), (50, 100), (100, 1000))


def load_actor(run: Path, action_dim: int):
    import jax
    import jax.numpy as jnp

    from dmc.agents.networks import GaussianActor

    hidden = (256, 256)
    rec = run / "result.json"
    if rec.exists():
        hidden = tuple(json.loads(rec.read_text())["budgets"].get("hidden", hidden))
    from dmc import checkpoint
    from dmc.train.checkpoint import TRAIN_FORMAT

    blob = checkpoint.read(run / "checkpoint.msgpack", TRAIN_FORMAT, "training checkpoint")
    params = blob["state"]["actor"]["params"]
    net = GaussianActor(action_dim, hidden)
    f = jax.jit(lambda o: net.apply(params, o)[0])
    return lambda o: np.asarray(f(jnp.asarray(o, jnp.float32))), int(blob["state"]["step"])


def episode_steps(data) -> np.ndarray:
    """Each row's time index within its episode."""
    ends = np.flatnonzero(data.terminals.astype(bool) | data.timeouts.astype(bool))
    t = np.zeros(len(data), int)
    start = 0
    for e in [*ends, len(data) - 1]:
        if e < start:
            continue
        t[start:e + 1] = np.arange(e + 1 - start)
        start = e + 1
    return t


def rollout(domain: str, act, episodes: int, trace_steps: int = 60) -> dict:
    from dmc.domains import get_domain, make_env

    lens, rets, trace = [], [], []
    for i in range(episodes):
        env = make_env(get_domain(domain), 1000)
        o, _ = env.reset(seed=100_000 + i)  # the evaluation's initial states (dmc.evaluate)
        ret, t = 0.0, 0
        while True:
            if i == 0 and t < trace_steps:
                trace.append([round(float(o[1]), 4), round(float(o[5]), 3)])
            o, r, term, trunc, _ = env.step(act(o[None])[0])
            ret, t = ret + r, t + 1
            if term or trunc:
                break
        env.close()
        lens.append(t)
        rets.append(round(ret, 1))
    return {"lengths": lens, "returns": rets, "trace_angle_xvel_episode0": trace}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--domain", required=True)
    ap.add_argument("--target", required=True, type=Path)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    from dmc.data import load

    tar = load(args.target, domain=args.domain)
    t = episode_steps(tar)
    starts = np.flatnonzero(t == 0)
    first = [tar.observations[s:s + 100, 1] for s in starts]
    out = {"domain": args.domain, "target": args.target.name, "bins": BINS,
           "target_data": {"episodes": len(starts),
                           "max_torso_angle_first_100_steps": [round(float(np.abs(a).max()), 4) for a in first],
                           "note": "hopper terminates when |torso angle| > 0.2"},
           "runs": {}}
    for run in args.runs:
        act, step = load_actor(run, tar.action_dim)
        err = ((act(tar.observations) - tar.actions) ** 2).sum(-1)
        out["runs"][run.name] = {"step": step, **rollout(args.domain, act, args.episodes),
                                 "target_action_mse_by_step": [round(float(err[(t >= lo) & (t < hi)].mean()), 4)
                                                               for lo, hi in BINS]}
    text = json.dumps(out, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
