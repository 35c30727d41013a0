"""Every gap estimator against the simulator's oracle gap, on given source and target files.

For each estimator of ``dmc.gap.estimators`` (k-NN, DARA's classifier, IGDF's contrastive score,
OTDF's optimal transport, BOSA's dynamics model) this computes its per-source-sample values on
(source, target) with a run profile's budgets, turns them into a "gap-like" score (high = far from
the target) and reports its Spearman correlation and AUROC (top decile of the oracle gap vs the
rest) against the oracle gap of ``dmc.gap.oracle`` (the source transition replayed in the target
simulator).

    .venv/bin/python bench/estimator_oracle_report.py --source S.hdf5 --target T.hdf5 --domain hopper-gravity \\
        [--profile cpu] [--estimators knn,classifier,...] [--sample 20000] [--set classifier_steps=2000 ...] \\
        [--json rows.json] [--out table.md]

``--set`` overrides run-profile fields (values parsed as JSON, e.g. ``--set estimator_hidden=[32,32]``).
The numbers depend on the data: the paper's claim (its Sec. 6 and Appendix 2) is that the k-NN
score tracks the gap better than the learned estimators when the target data are few.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

USED_BY = {"knn": "dmc, dmc-k", "knn-conditional": "(ablation)", "classifier": "dara",
           "classifier-score": "dmc-classifier", "contrastive": "igdf", "transport": "otdf", "dynamics": "bosa"}


def parse_sets(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, _, raw = pair.partition("=")
        if not raw:
            sys.exit(f"--set expects key=value, got {pair!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


def report(source, target, domain: str, estimators: list[str], profile, seed: int, sample: int | None) -> list[dict]:
    from dmc.gap.estimators import estimate
    from dmc.gap.oracle import oracle_gap, oracle_metrics

    t0 = time.time()
    gap = oracle_gap(source, domain, sample=sample, seed=seed)
    base = {"domain": domain, "n_source": len(source), "n_target": len(target),
            "n_oracle": int(np.isfinite(gap).sum()), "oracle_s": round(time.time() - t0, 1)}
    rows = []
    for name in estimators:
        est = estimate(name, source, target, profile, seed)
        m = oracle_metrics(est.gap_like, gap)
        rows.append({**base, "estimator": name, "used_by": USED_BY.get(name, ""), "spearman": m["spearman"],
                     "auroc": m["auroc"], "mean_gap": m["mean_gap"], **closest_tenth(est.gap_like, gap),
                     "seconds": round(est.seconds, 1)})
        print(json.dumps(rows[-1]), file=sys.stderr)
    return rows


def closest_tenth(gap_like: np.ndarray, gap: np.ndarray) -> dict:
    """Mean oracle gap of the tenth of the source the estimator puts closest to the target, and of
    all rows. DmC's guidance asks for samples like that tenth (y is a percentile in [kappa, 100],
    kappa = 90), so if that tenth is not closer to the target dynamics, no generator guided by this
    score can give samples that are. Means, not medians: on hopper-gravity 60% of the source rows have
    the same oracle gap (0.0297), so every median is that value."""
    ok = np.isfinite(gap) & np.isfinite(gap_like)
    g, s = gap[ok], gap_like[ok]
    closest = s <= np.quantile(s, 0.1)
    return {"mean_gap_closest10": round(float(g[closest].mean()), 5), "mean_gap_all": round(float(g.mean()), 5)}


def markdown(rows: list[dict]) -> str:
    out = ["| domain | N source | N target | estimator | used by | Spearman(gap-like, gap) | AUROC top-10% gap | "
           "mean gap, closest 10% | mean gap, all | s |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['domain']} | {r['n_source']} | {r['n_target']} | {r['estimator']} | {r['used_by']} | "
                   f"{r['spearman']:.3f} | {r['auroc']:.3f} | {r['mean_gap_closest10']:.5f} | "
                   f"{r['mean_gap_all']:.5f} | {r['seconds']:.1f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    from dmc.data import load
    from dmc.domains import get_domain
    from dmc.experiments import get_run_profile
    from dmc.gap.estimators import ESTIMATORS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", required=True, help="source dataset file (collected in the domain's source)")
    p.add_argument("--target", required=True, help="target dataset file")
    p.add_argument("--domain", required=True, help="the target domain, e.g. hopper-gravity")
    p.add_argument("--estimators", default=",".join(ESTIMATORS), help="comma-separated (default: all)")
    p.add_argument("--profile", default="cpu", help="run profile whose estimator budgets to use")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a profile field")
    p.add_argument("--sample", type=int, help="simulate the oracle gap on this many source rows only")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the rows as JSON here")
    p.add_argument("--out", help="also write the Markdown table here")
    args = p.parse_args(argv)

    d = get_domain(args.domain)
    source, target = load(args.source, domain=d.source), load(args.target, domain=d)
    profile = get_run_profile(args.profile, **parse_sets(args.set))
    rows = report(source, target, d.name, [e for e in args.estimators.split(",") if e], profile, args.seed,
                  args.sample)
    table = markdown(rows)
    print(table)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    if args.out:
        Path(args.out).write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
