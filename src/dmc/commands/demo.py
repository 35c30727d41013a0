"""``dmc demo``: the job ``make demo`` runs.

Until the training pipeline lands, the demo shows what exists end to end: the domain registry, a
small dataset rolled out with a random policy in a shifted domain, its summary, and the fidelity
check that tells the shifted dynamics apart from the source dynamics.
"""

from __future__ import annotations

from pathlib import Path

from dmc.commands import print_json


def register(sub) -> None:
    p = sub.add_parser("demo", help="a small end-to-end run of what dmc can do now")
    p.add_argument("--domain", default="hopper-gravity")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--out", default="runs/demo", help="folder for the demo's files")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from dmc.benchmark.make import make_dataset
    from dmc.data import fidelity, load
    from dmc.domains import get_domain, list_domains, normalized_score

    d = get_domain(args.domain)
    out = Path(args.out)
    path, summary = make_dataset(d.name, "random", episodes=args.episodes, seed=0,
                                 out=out / f"{d.name}-random.hdf5")
    check = fidelity(load(path, domain=d.name), d.name)
    if args.json:
        print_json({"domains": [x.name for x in list_domains()], "dataset": summary, "check": check})
        return 0
    print(f"{len(list_domains())} domains: {', '.join(x.name for x in list_domains())}\n")
    r = summary["returns"]
    print(f"rolled out {summary['episodes']} random-policy episodes in {d.name} -> {path}")
    print(f"  {summary['n']} transitions, return mean {r['mean']:.1f} (min {r['min']:.1f}, max {r['max']:.1f})")
    print(f"  normalized score of the random policy: {float(normalized_score(d, r['mean'])):.1f}\n")
    print("one-step dynamics fidelity (median MAE of simulated vs recorded next state):")
    print(f"  under {check['domain']:<18} {check['target_error']:.2e}")
    print(f"  under {check['source_domain']:<18} {check['source_error']:.2e}")
    print("the data matches the domain it was collected in" if check["target_error"] < 0.5 * check["source_error"]
          else "WARNING: the data does not clearly match its domain")
    return 0
