"""``dmc domains``: the 12 robot x shift domains."""

from __future__ import annotations

from dmc.commands import print_json
from dmc.domains import list_domains


def register(sub) -> None:
    p = sub.add_parser("domains", help="list the domains, their edits and reference returns")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=run)


def run(args) -> int:
    rows = [d.describe() for d in list_domains()]
    if args.json:
        print_json(rows)
        return 0
    print(f"{'domain':<22} {'obs':>4} {'act':>4} {'J_random':>10} {'J_expert':>10}  edits")
    for r in rows:
        edits = "; ".join(
            f"{e['joint']} {e['range_from']}->{e['range_to']} {e['unit']}" if "joint" in e
            else f"gravity {e['to']}" if e.get("option") == "gravity"
            else next(iter(e.values()))
            for e in r["edits"]
        )
        ref = r["reference"]
        print(f"{r['name']:<22} {r['obs_dim']:>4} {r['action_dim']:>4} {ref['random']:>10.2f} {ref['expert']:>10.2f}  {edits or '-'}")
    return 0
