"""``dmc run``: one experiment, every stage, cached by content."""

from __future__ import annotations


from dmc.commands import add_target_dir, non_negative_int, positive_int, print_json
from dmc.errors import DmcError


def register(sub) -> None:
    p = sub.add_parser("run", help="run one task end to end: datasets, scores, diffusion, training, evaluation")
    p.add_argument("--task", help="e.g. hopper-gravity-m-m; without it, --source and --target are data with no "
                   "simulator: the policy is trained and exported, nothing is evaluated")
    p.add_argument("--obs-dim", type=int, metavar="N", help="without --task: the observation width the files must have")
    p.add_argument("--act-dim", type=int, metavar="N", help="without --task: the action width the files must have")
    p.add_argument("--algo", default="dmc", help="dmc, iql, dara, bosa, srpo, igdf, otdf, or an ablation "
                   "(dmc-k alias dmc-no-diffusion, dmc-upsample-target, dmc-no-guidance, dmc-classifier, "
                   "dmc-no-q-weight), dmc-official, dmc-robust (docs/protocol.md), or the target-only references "
                   "iql-target (IQL on the target data) and bc-target (behaviour cloning of it)")
    p.add_argument("--profile", default="cpu", help="demo | cpu | long | paper")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--seeds", metavar="S,S,...", help="several seeds in one process, training vmapped "
                   "(e.g. 0,1,2); each seed still gets its own run folder and record. For accelerators: on a CPU, "
                   "one process per core is as fast (BENCHMARKS.md)")
    p.add_argument("--source", help="source dataset: a file, a Minari folder, or minari:ID from the local Minari root "
                   "(default: made with the bundled behaviour policies)")
    p.add_argument("--target", help="target dataset file (default: the task's published OTDF file, see "
                   "--target-dir; without it, made with the behaviour policies where they exist)")
    add_target_dir(p, "fill it with dmc data fetch otdf")
    p.add_argument("--runs", default="runs", help="folder for run outputs (default runs/)")
    p.add_argument("--name", help="run folder name (default <task>-<algo>-<profile>-s<seed>)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a profile field, e.g. --set iql_steps=50000 --set diffusion.num_samples=100000")
    p.add_argument("--publish", metavar="DIR", help="also write the result record to DIR/<profile>/<name>.json "
                   "(e.g. results/, which dmc report reads)")
    p.add_argument("--wandb", action="store_true", help="also log to W&B (offline unless WANDB_MODE/WANDB_API_KEY)")
    p.add_argument("--log-every", type=positive_int, default=1000, metavar="N",
                   help="log the training losses every N learner steps (TensorBoard under <run>/tb/, and W&B); "
                        "logging only, no number changes (default 1000)")
    p.add_argument("--print-config", action="store_true",
                   help="print the run's whole configuration (the profile with --set and the algorithm's fixed "
                        "fields, its diffusion profile, the algorithm) as JSON and exit without running")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_cmd)


def resolved_config(algo: str, profile) -> dict:
    """What a run of ``algo`` under ``profile`` is configured with, every value (``--print-config``)."""
    import dataclasses

    from dmc.diffusion.profiles import get_profile
    from dmc.experiments.algos import get_algo

    from dmc.experiments.pipeline import treatment_for

    a = get_algo(algo)
    p = a.profile(profile)
    algo_fields = {**dataclasses.asdict(a), "treatment": dataclasses.asdict(treatment_for(a, p))}  # as it runs
    return {"algo": algo_fields, "profile": p.name, "budgets": p.budgets(),
            "diffusion": dataclasses.asdict(get_profile(p.diffusion, **p.diffusion_overrides))}


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise DmcError(f"--seeds: expected comma-separated integers like 0,1,2, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise DmcError(f"--seeds: expected integers >= 0, got {text!r}")
    return seeds  # run_seeds rejects an empty or repeated list


def _check_name_fits(name: str | None, publish) -> None:
    """Refuse, before any work, a ``--name`` too long for a file name: the run folder ``<name>/`` and, with
    ``--publish``, the record ``<name>.json`` are written only after training."""
    from dmc.paths import NAME_MAX

    limit = NAME_MAX - len(".json") if publish else NAME_MAX
    if name is not None and len(name.encode()) > limit:
        why = f" (with --publish the record is {name[:12]}....json)" if publish else ""
        raise DmcError(f"--name: {len(name.encode())} bytes, longer than a file name may be{why}; give a name of "
                       f"at most {limit} characters")


def run_cmd(args) -> int:
    from dmc.experiments import run, run_seeds
    from dmc.experiments.pipeline import profile_with

    _check_name_fits(args.name, args.publish)
    profile = profile_with(args.profile, args.set)  # the parser dx.run(..., overrides=) uses
    if args.print_config:
        print_json(resolved_config(args.algo, profile))
        return 0
    quiet = args.quiet or args.json
    task = args.task
    if task is None:  # data with no simulator
        from dmc.experiments.tasks import data_task

        if not (args.source and args.target):
            raise DmcError("dmc run: give --task (e.g. hopper-gravity-m-m), or --source and --target for data with "
                           "no simulator")
        task = data_task(args.source, args.target, args.obs_dim, args.act_dim)
    elif args.obs_dim is not None or args.act_dim is not None:
        raise DmcError("--obs-dim/--act-dim are for data with no simulator (no --task); a task's domain fixes them")
    if args.seeds:
        if args.name:
            raise DmcError("--name names one run; with --seeds every seed gets its default run name")
        recs = run_seeds(task, args.algo, profile, parse_seeds(args.seeds), source=args.source,
                         target=args.target, runs_dir=args.runs, quiet=quiet, wandb=args.wandb, publish=args.publish,
                         target_dir=args.target_dir, log_every=args.log_every)
    else:
        recs = [run(task, args.algo, profile, args.seed, source=args.source, target=args.target,
                    runs_dir=args.runs, name=args.name, quiet=quiet, wandb=args.wandb, publish=args.publish,
                    target_dir=args.target_dir, log_every=args.log_every)]
    keys = ("task", "algo", "seed", "profile", "run_dir", "normalized_score", "stage_seconds")
    if args.json:
        summaries = [{k: rec[k] for k in (*keys, "final_evaluation") if k in rec} for rec in recs]
        print_json(summaries if args.seeds else summaries[0])
        return 0
    for rec in recs:
        ns = rec["normalized_score"]
        if ns is None:  # no simulator: the offline diagnostics of the last chunk
            last = rec["curve"][-1]
            print(f"\n{rec['task']} {rec['algo']} seed {rec['seed']} ({rec['profile']}): not evaluated (no "
                  f"simulator); target action MSE {last['target_action_mse']:.4f}, Q on target rows "
                  f"{last.get('q_tar', float('nan')):.2f}")
        else:
            print(f"\n{rec['task']} {rec['algo']} seed {rec['seed']} ({rec['profile']}): "
                  f"normalized score last {ns['last']:.1f}, best {ns['best']:.1f}")
            fe = rec.get("final_evaluation")
            if fe:  # the same two policies without the noise of a few episodes
                print(f"over {fe['episodes']} episodes: " + ", ".join(
                    f"{w} (step {fe[w]['step']}) {fe[w]['normalized']:.1f} ± {fe[w]['se']:.1f}, "
                    f"{fe[w]['falls']} fell" for w in ("final", "best") if w in fe))
        print("stage seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in rec["stage_seconds"].items()))
        print(f"run folder: {rec['run_dir']} (checkpoint, metrics.jsonl, tb/, result.json, policy.safetensors)")
    return 0
