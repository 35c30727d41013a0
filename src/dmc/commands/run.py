"""``dmc run``: one experiment, every stage, cached by content."""

from __future__ import annotations

from dmc.commands import print_json


def register(sub) -> None:
    p = sub.add_parser("run", help="run one task end to end: datasets, scores, diffusion, training, evaluation")
    p.add_argument("--task", required=True, help="e.g. hopper-gravity-m-m")
    p.add_argument("--algo", default="dmc", help="dmc, iql, dara, bosa, srpo, igdf, otdf, or an ablation "
                   "(dmc-k, dmc-upsample-target, dmc-no-guidance, dmc-classifier, dmc-no-q-weight), or iql-target (IQL on the target data alone)")
    p.add_argument("--profile", default="cpu", help="demo | cpu | paper")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--source", help="source dataset file (default: made with the behaviour policies)")
    p.add_argument("--target", help="target dataset file (default: made with the behaviour policies)")
    p.add_argument("--runs", default="runs", help="folder for run outputs (default runs/)")
    p.add_argument("--name", help="run folder name (default <task>-<algo>-<profile>-s<seed>)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a profile field, e.g. --set iql_steps=50000 --set diffusion.num_samples=100000")
    p.add_argument("--publish", metavar="DIR", help="also write the result record to DIR/<profile>/<name>.json "
                   "(e.g. results/, which dmc report reads)")
    p.add_argument("--wandb", action="store_true", help="also log to W&B (offline unless WANDB_MODE/WANDB_API_KEY)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_cmd)


def run_cmd(args) -> int:
    from dmc.experiments import get_run_profile, run
    from dmc.experiments.profiles import parse_run_overrides

    profile = get_run_profile(args.profile, **parse_run_overrides(args.set, args.profile))
    rec = run(args.task, args.algo, profile, args.seed, source=args.source, target=args.target,
              runs_dir=args.runs, name=args.name, quiet=args.quiet or args.json, wandb=args.wandb, publish=args.publish)
    if args.json:
        print_json({k: rec[k] for k in ("task", "algo", "seed", "profile", "normalized_score", "stage_seconds")})
        return 0
    ns = rec["normalized_score"]
    print(f"\n{rec['task']} {rec['algo']} seed {rec['seed']} ({rec['profile']}): "
          f"normalized score last {ns['last']:.1f}, best {ns['best']:.1f}")
    print("stage seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in rec["stage_seconds"].items()))
    return 0
