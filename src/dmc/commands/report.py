"""``dmc report``: tables, figures and an HTML page from run records (sweeps, run folders, results/)."""

from __future__ import annotations

import sys

from dmc.commands import add_force, print_json


def register(sub) -> None:
    p = sub.add_parser("report", help="tables (CSV, Markdown, LaTeX), figures and an HTML page from run records")
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="a folder (searched recursively for result.json, *.jsonl, *.json), a .jsonl or a .json file")
    p.add_argument("--out", default="report", help="folder for the report (default report/)")
    p.add_argument("--intro", metavar="FILE", help="Markdown placed after results.md's header")
    p.add_argument("--markdown", metavar="FILE", help="also write results.md to FILE (e.g. RESULTS.md), links "
                   "relative to it")
    add_force(p)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=report_cmd)


def report_cmd(args) -> int:
    from dmc.experiments.report import write_report

    written = write_report(args.paths, args.out, quiet=args.quiet or args.json, intro=args.intro, markdown=args.markdown,
                           force=args.force)
    for s in written["skipped"]:  # never dropped silently, and on stderr even with --json or --quiet
        print(f"skipped {s['from']}: {s['reason']}", file=sys.stderr)
    if args.json:
        print_json(written)
        return 0
    for key in ("csv", "aggregate_csv", "md", "tex", "html", "markdown"):
        if key in written:
            print(written[key])
    for path in written["figures"]:
        print(path)
    return 0
