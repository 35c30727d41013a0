"""``dmc demo``: the job ``make demo`` runs — one small task end to end, DmC, IQL and IQL on the
target data alone (``iql-target``, the bar a cross-domain method must clear) side by side.

Datasets are made with the bundled behaviour policies, then each algorithm runs every stage on
the ``demo`` profile. It ends with a table (last and best normalized score, stage times) and a
figure of the learning curves.
"""

from __future__ import annotations

from pathlib import Path

from dmc.commands import add_target_dir, print_json


def register(sub) -> None:
    p = sub.add_parser("demo", help="one small task end to end: DmC, IQL and target-only IQL side by side (demo profile)")
    p.add_argument("--task", default="hopper-gravity-m-m")
    p.add_argument("--algos", default="dmc,iql,iql-target",
                   help="comma-separated; iql-target (IQL on the target data alone) is the bar a cross-domain method must clear")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/demo", help="folder for the demo's runs and figure")
    add_target_dir(p, "without the task's file there, a target made with the bundled behaviour policies")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a demo-profile field, e.g. --set iql_steps=2000 --set diffusion.train_steps=500")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from dmc.experiments import get_run_profile, run as run_experiment
    from dmc.experiments.figures import learning_curves
    from dmc.experiments.profiles import parse_run_overrides

    out = Path(args.out)
    profile = get_run_profile("demo", **parse_run_overrides(args.set))
    records = [run_experiment(args.task, algo, profile, args.seed, runs_dir=out, quiet=args.quiet or args.json,
                              target_dir=args.target_dir)
               for algo in args.algos.split(",")]
    fig = learning_curves(records, out / f"{args.task}-curves.png", title=f"{args.task} (demo profile)")
    if args.json:
        print_json({"records": [{k: r[k] for k in ("algo", "normalized_score", "stage_seconds", "target_file")} for r in records],
                    "figure": str(fig)})
        return 0
    print(f"\n{args.task}, demo profile, seed {args.seed}, target data {Path(records[0]['target_file']).name}")
    print(f"{'algo':<12} {'last':>7} {'best':>7} {'seconds':>8}")
    for r in records:
        ns = r["normalized_score"]
        print(f"{r['algo']:<12} {ns['last']:>7.1f} {ns['best']:>7.1f} {sum(r['stage_seconds'].values()):>8.0f}")
    print(f"\nlearning curves: {fig}")
    return 0
