"""Re-pick a bundled source medium policy by D4RL's medium level among the checkpoints its card kept.

    .venv/bin/python bench/repick_medium.py --domain walker2d-source

For policies exported before ``MEDIUM_RETURN`` had their robot (the run's curve was not kept, so
only the card's checkpoints are candidates). Bumps the card's ``revision``, which renames the cached
datasets made with the domain's policies, so old files are not reused. Prints the new card's medium.
"""

from __future__ import annotations

import argparse
import json

from dmc.behavior.policies import MEDIUM_RETURN, repick_medium
from dmc.domains import get_domain


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", required=True)
    args = ap.parse_args()
    d = get_domain(args.domain)
    if d.robot.name not in MEDIUM_RETURN:
        ap.error(f"--domain {args.domain}: no D4RL medium level for {d.robot.name} in MEDIUM_RETURN")
    card = repick_medium(d.name, MEDIUM_RETURN[d.robot.name])
    print(json.dumps({k: card[k] for k in ("revision", "medium_rule", "medium_in_band", "medium_before")}
                     | {"medium": card["checkpoints"]["medium"]}, indent=2))


if __name__ == "__main__":
    main()
