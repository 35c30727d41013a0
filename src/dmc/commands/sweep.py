"""``dmc sweep``: a grid of runs from a YAML file or flags, locally or on Ray, resumable."""

from __future__ import annotations

from dmc.commands import add_target_dir, print_json


def _csv(text: str | None):
    return None if text is None else [v.strip() for v in text.split(",") if v.strip()]


def register(sub) -> None:
    p = sub.add_parser("sweep", help="run a grid of tasks x algos x seeds (resumable; local processes or Ray)")
    p.add_argument("config", nargs="?", help="sweep YAML (keys: tasks, algos, seeds, profile, set, out, backend, "
                   "address, workers, threads, retries, wandb, publish, target_dir, log_every, data: {task: {source: F, target: F}}, "
                   "also: [{tasks, algos, seeds}, ...]); flags override it, except that --tasks/--algos/--seeds "
                   "choose a slice of the grids it gives")
    p.add_argument("--tasks", help="comma-separated, e.g. hopper-gravity-m-m,walker2d-kinematic-m-e")
    p.add_argument("--algos", help="comma-separated, e.g. dmc,iql,otdf")
    p.add_argument("--seeds", help="comma-separated, e.g. 0,1,2")
    p.add_argument("--profile", help="demo | cpu | long | paper (default cpu)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a profile field in every run")
    p.add_argument("--backend", choices=["local", "ray"], help="local process pool (default) or Ray tasks")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--workers", type=int, help="concurrent runs (default: cores // threads)")
    p.add_argument("--threads", type=int, help="CPU threads per run (default 1)")
    p.add_argument("--retries", type=int, help="retries of a failed run (default 1)")
    p.add_argument("--log-every", type=int, metavar="N",
                   help="training losses every N learner steps in each run's TensorBoard log (default 1000)")
    p.add_argument("--out", help="sweep folder: runs/, results.jsonl, sweep.json (default sweeps/sweep)")
    p.add_argument("--publish", metavar="DIR", help="also write each finished record to DIR/<profile>/<name>.json")
    add_target_dir(p)
    p.add_argument("--wandb", action="store_true", default=None, help="also log each run to W&B (offline by default)")
    p.add_argument("--plan", action="store_true",
                   help="print the predicted core-hours per task (from the stage times of the records in --plan-from) "
                        "and the runs still to go, then exit without running")
    p.add_argument("--plan-from", action="append", metavar="DIR",
                   help="records to predict from (default: results/ and the sweep's runs)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run_cmd)


def run_cmd(args) -> int:
    from dmc.experiments.sweep import load_config, make_spec, run_sweep

    flags = {"tasks": _csv(args.tasks), "algos": _csv(args.algos), "seeds": _csv(args.seeds),
             "profile": args.profile, "overrides": args.set, "backend": args.backend, "address": args.address,
             "workers": args.workers, "threads": args.threads, "retries": args.retries, "out": args.out,
             "wandb": args.wandb, "publish": args.publish, "target_dir": args.target_dir, "log_every": args.log_every}
    if args.config:
        spec = load_config(args.config, **flags)
    else:
        spec = make_spec("dmc sweep flags", **{k: v for k, v in flags.items() if v is not None})
    if args.plan:
        return plan_cmd(spec, args)
    summary = run_sweep(spec, quiet=args.quiet or args.json)
    if args.json:
        print_json(summary)
    else:
        print(f"\nsweep {spec.out}: {summary['total']} runs, {summary['skipped']} already done, "
              f"{summary['finished']} finished, {len(summary['failed'])} failed ({summary['seconds']:.0f} s)")
        for f in summary["failed"]:
            print(f"  FAILED {f['name']} ({f['attempts']} attempts): {f['error']}")
        print(f"results: {summary['results']}  (dmc report {spec.out})")
    return 1 if summary["failed"] else 0


def plan_cmd(spec, args) -> int:
    """``dmc sweep --plan``: the grid's predicted cost, nothing run."""
    from pathlib import Path

    from dmc.experiments.costplan import format_plan, predict
    from dmc.experiments.profiles import get_run_profile, parse_run_overrides
    from dmc.experiments.sweep import plan

    sources = args.plan_from or [p for p in ("results", str(Path(spec.out) / "runs")) if Path(p).exists()]
    profile = get_run_profile(spec.profile, **parse_run_overrides(list(spec.overrides), spec.profile))
    result = predict(plan(spec), profile, sources)
    if args.json:
        print_json(result)
    else:
        print(format_plan(result))
    return 0
