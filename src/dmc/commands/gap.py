"""``dmc gap``: score source transitions by their k-NN domain gap to the target data (Sec. 5.1)."""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

from dmc.commands import SCORE_FILE, add_force, non_negative_int, positive_int, print_json


def register(sub) -> None:
    p = sub.add_parser("gap", help="k-NN domain-gap scores of source transitions against target data")
    p.add_argument("--source", required=True, help="source dataset (.hdf5, .npz or a Minari folder)")
    p.add_argument("--target", required=True, help="target dataset")
    p.add_argument("--k", type=positive_int, default=5, help="neighbour rank (default 5)")
    p.add_argument("--estimator", choices=["knn", "knn-conditional"], default="knn",
                   help="knn: s+a+s' (the paper's); knn-conditional: rho_sas - rho_sa (dynamics alone)")
    p.add_argument("--raw", action="store_true", help="raw features (the official code) instead of "
                   "standardising with the source statistics")
    p.add_argument("--exact", action="store_true", help="brute-force search (~24 min for 1M on 2 cores)")
    p.add_argument("--nlist", type=positive_int, help="IVF lists (default 2*sqrt(n))")
    p.add_argument("--nprobe", type=positive_int, help="IVF lists searched per query (default 4 from 1024 lists up, else 8; twice that for knn-conditional)")
    p.add_argument("--domain", help="check the datasets' widths against this domain")
    p.add_argument("--oracle-domain", help="also measure the true dynamics gap in this (target) domain's "
                   "simulator and how well the score ranks it")
    p.add_argument("--oracle-sample", type=positive_int, help="simulate only this many random source transitions")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--out", help="score file (.npz or .hdf5; default: into the cache)")
    add_force(p)
    p.add_argument("--no-figures", action="store_true", help="do not save the PNG figures")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    from dmc.data import check_same_robot, load
    from dmc.data.load import dataset_location, dataset_sha256
    from dmc.data.validate import check_pair
    from dmc.errors import DmcError
    from dmc.gap import SearchConfig, knn_scores, oracle_gap, oracle_metrics
    from dmc.gap.figures import save_figures
    from dmc.gap.io import save_scores
    from dmc.paths import check_output, dmc_home

    t0 = time.time()
    if args.out and Path(args.out).suffix not in (".npz", ".hdf5", ".h5"):
        raise DmcError(f"--out {args.out}: expected a .npz or .hdf5 file name")
    if args.out:
        check_output(args.out, {"--source": args.source, "--target": args.target}, force=args.force, kind=SCORE_FILE)
    domain = args.domain or args.oracle_domain
    source = load(args.source, domain=domain)
    target = load(args.target, domain=domain)
    check_same_robot(source, target, args.source, args.target)
    for warning in check_pair(args.source, args.target, source, target):
        print(f"warning: {warning}", file=sys.stderr, flush=True)
    inputs = {
        "source": {"path": str(args.source), "sha256": dataset_sha256(dataset_location(args.source)), "n": len(source)},
        "target": {"path": str(args.target), "sha256": dataset_sha256(dataset_location(args.target)), "n": len(target)},
    }
    search = SearchConfig(nlist=args.nlist, nprobe=args.nprobe, seed=args.seed, quiet=args.quiet)
    result = knn_scores(source, target, k=args.k, estimator=args.estimator, standardize=not args.raw,
                        exact=args.exact, search=search, quiet=args.quiet)
    out = Path(args.out) if args.out else None
    if out is None:
        key = hashlib.sha256(json.dumps({"inputs": [inputs["source"]["sha256"], inputs["target"]["sha256"]],
                                         "k": args.k, "estimator": args.estimator, "raw": args.raw,
                                         "exact": args.exact, "nlist": args.nlist, "nprobe": args.nprobe,
                                         "seed": args.seed}, sort_keys=True).encode()).hexdigest()[:16]
        out = dmc_home() / "gap" / f"{key}.npz"

    report = {"inputs": inputs, "config": result.config, "summary": result.summary()}
    extra_arrays = {}
    if args.oracle_domain:
        gap = oracle_gap(source, args.oracle_domain, sample=args.oracle_sample, seed=args.seed, quiet=args.quiet)
        m = oracle_metrics(result.rho, gap)
        report["oracle"] = {"domain": args.oracle_domain, "estimator": args.estimator,
                            "score": "rho (high = far from target; ranks like -w)", **m}
        extra_arrays["oracle_gap"] = gap
    save_scores(result, out, meta={"inputs": inputs, "oracle": report.get("oracle")}, extra_arrays=extra_arrays)
    report["out"] = str(out)
    if not args.no_figures:
        report["figures"] = save_figures(result, out.with_suffix(""))
    report["seconds"] = round(time.time() - t0, 2)
    if args.json:
        print_json(report)
        return 0
    s = report["summary"]
    r, w = s["rho"], s["w"]
    print(f"{args.estimator} gap scores, k={args.k}, {'raw' if args.raw else 'standardised'} features: "
          f"{s['n_source']} source vs {s['n_target']} target transitions ({report['seconds']:.1f} s)")
    print(f"  rho  min {r['min']:.3f}  median {r['median']:.3f}  max {r['max']:.3f}  mean {r['mean']:.3f}  std {r['std']:.3f}")
    print(f"  w    min {w['min']:.3f}  median {w['median']:.3f}  max {w['max']:.3f}  mean {w['mean']:.3f}")
    print(f"  KL(source || target) estimate (Eq. 6) {s['kl_estimate']:.3f}")
    if "oracle" in report:
        o = report["oracle"]
        print(f"  oracle in {o['domain']}: mean gap {o['mean_gap']:.3f} over {o['n']} transitions; "
              f"Spearman(rho, gap) {o['spearman']:.3f}, AUROC (top 10% gap) {o['auroc']:.3f}")
    print(f"wrote {out}")
    for f in report.get("figures", {}).values():
        print(f"wrote {f}")
    return 0
