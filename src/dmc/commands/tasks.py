"""``dmc tasks``: the paper's 72 tasks, their source and target data, and what is available here."""

from __future__ import annotations

from pathlib import Path

from dmc.commands import add_target_dir, print_json


def register(sub) -> None:
    p = sub.add_parser("tasks", help="list the 72 tasks, their source dataset and published target file, "
                       "and which are available here")
    add_target_dir(p)
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=run)


def run(args) -> int:
    from dmc.experiments.tasks import task_table

    rows = task_table(args.target_dir)
    if args.json:
        print_json(rows)
        return 0
    mark = {"ok": "yes", "missing": "no", "mismatch": "BAD"}
    specs = [f"{r['source']['domain']} {r['source']['quality']} {r['source']['size']:,}" for r in rows]
    wt, ws, wf = (max(len(x) for x in col) for col in ([r["task"] for r in rows], specs,
                                                       [r["target"]["file"] for r in rows]))
    print(f"{'task':<{wt}}  {'source dataset (D4RL size)':<{ws}}  src  {'published target file':<{wf}}  tgt")
    for r, spec in zip(rows, specs):
        src = "yes" if r["source"]["available"] else "no"
        print(f"{r['task']:<{wt}}  {spec:<{ws}}  {src:<3}  {r['target']['file']:<{wf}}  {mark[r['target']['status']]}")
    n_src = sum(r["source"]["available"] for r in rows)
    n_tgt = sum(r["target"]["available"] for r in rows)
    bad = sorted({r["target"]["file"] for r in rows if r["target"]["status"] == "mismatch"})
    folder = Path(rows[0]["target"]["path"]).parent
    print(f"\n{len(rows)} tasks: source makeable here for {n_src} (bundled behaviour policies), "
          f"published target present for {n_tgt} (in {folder}, {rows[0]['target']['folder_from']})")
    if bad:
        print(f"sha256 mismatch (BAD): {', '.join(bad)}; replace with dmc data fetch otdf")
    if n_tgt < len(rows):
        print("get the target files: dmc data fetch otdf --from DIR, or dmc data fetch otdf (download)")
    return 0
