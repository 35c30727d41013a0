"""How much of a score is evaluation noise: a run's exported policy again with its record's episodes
and with many more.

A run's record scores each evaluation with a few episodes (10 in the cpu and long profiles). On a
task where an episode either walks, stands or falls (walker2d), a 10-episode mean has a standard
error of several points, and the best of 30 such evaluations (the paper's metric) is mostly the
top of that noise. For each finished run folder this re-evaluates the final policy (or, with
``--best``, the best-evaluated one) first with the record's own episodes, which must give the
record's number back (the same starts, ``reset(seed=100000 + i)``), then with ``--episodes``, and
reports the mean, its standard error, the mean episode length and how many episodes fell.

    .venv/bin/python bench/eval_noise_report.py run-cache/RUN [RUN ...] --episodes 100 [--best] \\
        [--out results/diagnosis/X.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def recorded(run: Path, best: bool) -> tuple[float, int, int]:
    """The record's score of the policy that is re-evaluated, its step and the record's episode count."""
    rec_file = run / "result.json"
    if not rec_file.exists():
        raise SystemExit(f"{run}: no result.json; only a finished run has an exported policy to re-evaluate")
    rec = json.loads(rec_file.read_text())
    curve = rec["curve"]
    row = max(curve, key=lambda r: r["normalized"]) if best else curve[-1]  # max keeps the first of ties
    return float(row["normalized"]), int(row["step"]), int(rec["budgets"].get("eval_episodes", 10))


def summary(ev: dict) -> dict:
    """The evaluation's episode count, mean with its standard error, return, length and falls."""
    from dmc.evaluate import with_standard_error

    return {"episodes": ev["episodes"], **with_standard_error(ev, ev["episodes"])}


def report(run: Path, episodes: int, best: bool) -> dict:
    from dmc.policy import BEST_FILE, POLICY_FILE, evaluate

    score, step, rec_episodes = recorded(run, best)
    file = run / (BEST_FILE if best else POLICY_FILE)
    again, many = evaluate(file, episodes=rec_episodes), evaluate(file, episodes=episodes)
    return {"run": run.name, "which": "best" if best else "final", "step": step, "domain": again["domain"],
            "record": score, "again": summary(again), "reproduces_record": again["normalized"] == score,
            "many": summary(many)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run folders (result.json and policy files)")
    ap.add_argument("--episodes", type=int, default=100, help="episodes of the long re-evaluation (default 100)")
    ap.add_argument("--best", action="store_true", help="the best-evaluated policy instead of the final one")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    if args.episodes < 2:
        ap.error(f"--episodes {args.episodes}: need at least 2 for a standard error")
    rows = []
    for run in args.runs:
        r = report(run, args.episodes, args.best)
        rows.append(r)
        a, m = r["again"], r["many"]
        print(f"{r['run']} ({r['which']}, {r['step']}): record {r['record']:.1f}, again {a['normalized']:.1f} "
              f"({'same' if r['reproduces_record'] else 'DIFFERS'}), {m['episodes']} episodes "
              f"{m['normalized']:.1f} ± {m['se']:.1f} (length {m['length_mean']:.0f}, "
              f"{m['falls']} of {m['episodes']} fell)", flush=True)
    if args.out:
        from dmc.paths import write_text_atomic

        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(args.out, json.dumps({"episodes": args.episodes, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
