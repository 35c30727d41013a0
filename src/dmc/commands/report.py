"""``dmc report``: tables, figures and an HTML page from run records (sweeps, run folders, results/)."""

from __future__ import annotations

import sys

from dmc.commands import add_force, print_json


def register(sub) -> None:
    p = sub.add_parser("report", help="tables (CSV, Markdown, LaTeX), figures and an HTML page from run records")
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="a folder (searched recursively for result.json, *.jsonl, *.json), a .jsonl or a .json file")
    p.add_argument("--out", default="report", help="folder for the report (default report/)")
    p.add_argument("--intro", metavar="FILE", help="Markdown placed after the Markdown page's header")
    p.add_argument("--markdown", metavar="FILE", help="write the results page to FILE (e.g. RESULTS.md) instead of "
                   "results.md: what was run, per-task tables, aggregates, learning curves; links relative to it")
    p.add_argument("--archive", metavar="FILE", help="write the runs of older or changed profiles (-v2, @native, "
                   "+field=value) to FILE, every table, and leave them out of the rest")
    p.add_argument("--findings", metavar="FILE", help="Markdown of '## ' questions, listed and linked at the end of "
                   "the --markdown page")
    p.add_argument("--protocol", metavar="FILE", help="the protocol the runs follow, named with its last commit on "
                   "the --markdown page")
    p.add_argument("--aggregate", metavar="ALGOS", help="comma-separated algorithms that enter the aggregates "
                   "(e.g. the protocol's dmc,dmc-robust,iql,iql-target,otdf); the others get pairwise comparisons "
                   "only (default: every algorithm)")
    add_force(p)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=report_cmd)


def _algos(text: str | None) -> tuple[str, ...] | None:
    """--aggregate's names, each checked against the known algorithms (an unknown one is an error naming it)."""
    if text is None:
        return None
    from dmc.errors import DmcError
    from dmc.experiments.algos import get_algo

    names = tuple(v.strip() for v in text.split(",") if v.strip())
    if not names:
        raise DmcError("--aggregate: expected one or more comma-separated algorithm names, got none")
    for name in names:
        try:
            get_algo(name)
        except DmcError as e:
            raise DmcError(f"--aggregate: {e}") from None
    return names


def report_cmd(args) -> int:
    from dmc.experiments.report import write_report

    written = write_report(args.paths, args.out, quiet=args.quiet or args.json, intro=args.intro,
                           markdown=args.markdown, force=args.force, archive=args.archive, findings=args.findings,
                           protocol=args.protocol, aggregate=_algos(args.aggregate))
    for s in written["skipped"]:  # never dropped silently, and on stderr even with --json or --quiet
        print(f"skipped {s['from']}: {s['reason']}", file=sys.stderr)
    if args.json:
        print_json(written)
        return 0
    for key in ("csv", "aggregate_csv", "pairwise_csv", "md", "tex", "html", "archive"):
        if key in written:
            print(written[key])
    for path in written["figures"]:
        print(path)
    return 0
