"""What the evaluations cost in a run: the simulator and the policy's share, from a finished run folder.

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        taskset -c 0 .venv/bin/python bench/bench_eval.py sweeps/campaign/runs/<run> [...]

A cpu-profile run evaluates 12 times (10 episodes in the target simulator and 10 in the source's, the
policy of that step) and at the end twice 100 target episodes (the final and the best policy). This
times both with the run's exported final policy (the NumPy actor: the loop's jitted actor costs about
the same per call, one call per time step for all live episodes) and states them against the run's
own train-stage seconds (its record's ``stage_seconds``, which include the evaluations).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path


def timed(policy):
    spent = [0.0]

    def act(obs):
        t0 = time.perf_counter()
        out = policy(obs)
        spent[0] += time.perf_counter() - t0
        return out

    return act, spent


def measure(folder: Path, evaluations: int, episodes: int, final: int) -> dict:
    from dmc.evaluate import evaluate_policy
    from dmc.policy import load_policy

    policy = load_policy(folder)
    record = json.loads((folder / "result.json").read_text())
    target, source = policy.card["target_domain"], policy.card["source_domain"]
    out = {"run": folder.name, "train_stage_seconds": record["stage_seconds"]["train"]}
    for name, domain, n in (("target", target, episodes), ("source", source, episodes), ("final", target, final)):
        act, spent = timed(policy)
        t0 = time.perf_counter()
        ev = evaluate_policy(domain, act, n)
        wall = time.perf_counter() - t0
        out[name] = {"domain": domain, "episodes": n, "seconds": wall, "policy_seconds": spent[0],
                     "env_steps": ev["length_mean"] * n, "normalized": ev["normalized"]}
    per_eval = out["target"]["seconds"] + out["source"]["seconds"]
    total = evaluations * per_eval + 2 * out["final"]["seconds"]
    out["evaluations_seconds"] = total
    out["share_of_train_stage"] = total / out["train_stage_seconds"]
    out["policy_share_of_evaluation"] = sum(out[k]["policy_seconds"] for k in ("target", "source", "final")) / \
        sum(out[k]["seconds"] for k in ("target", "source", "final"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--evaluations", type=int, default=12)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--final", type=int, default=100)
    args = ap.parse_args()
    result = {"machine": platform.processor() or platform.machine(),
              "runs": [measure(f, args.evaluations, args.episodes, args.final) for f in args.runs]}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
