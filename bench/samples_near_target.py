"""What a finished set of rows does next to the target's states, without sampling anything.

For rows already on disk (a run's cached diffusion stage `synthetic.hdf5`, e.g. the target-side
samples of dmc-upsample-target, or any dataset), report ``diffusion_gap_report.action_gap``: for each
target row its 5 nearest rows of the set by state (standardised by the source's state statistics),
their mean distance and ‖a − a_tar‖², by the target row's step in its episode.

    .venv/bin/python bench/samples_near_target.py --source S.hdf5 --target T.hdf5 SET.hdf5 [SET2.hdf5 ...] \\
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sets", nargs="+", help="row files (D4RL keys), e.g. <diffusion stage>/synthetic.hdf5")
    ap.add_argument("--source", required=True, help="the source data whose state statistics standardise")
    ap.add_argument("--target", required=True)
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--json", help="write the numbers here too")
    args = ap.parse_args(argv)

    from diffusion_gap_report import action_gap

    from dmc.data import load
    from dmc.gap.knn import source_standardizer
    from dmc.paths import file_sha256, write_text_atomic

    s_mean, s_std = source_standardizer(load(args.source).observations)
    target = load(args.target)
    report = {"source": args.source, "source_sha256": file_sha256(args.source), "target": args.target,
              "target_sha256": file_sha256(args.target), "k": args.k,
              "target_floor": action_gap(target, target, s_mean, s_std, k=args.k, exclude_self=True), "sets": {}}
    for path in args.sets:
        rows = load(path)
        report["sets"][path] = {"n": len(rows), **action_gap(rows, target, s_mean, s_std, k=args.k)}
    if args.json:
        write_text_atomic(args.json, json.dumps(report, indent=2))
    for name, r in [("target's other rows (floor)", report["target_floor"]), *report["sets"].items()]:
        bins = " ".join(f"{k.removeprefix('action_gap_steps_')}: {v:.3f}" for k, v in r.items()
                        if k.startswith("action_gap_steps_"))
        print(f"{name}: state distance {r['state_distance']:.3f}, action gap {r['action_gap']:.3f} ({bins})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
