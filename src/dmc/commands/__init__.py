"""CLI subcommands. Each module has ``register(subparsers)``; the work lives in the Python API."""

from __future__ import annotations

import argparse
import json


def print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=float))


def add_target_dir(p, fallback: str = "") -> None:
    """``--target-dir``, where a task's published OTDF target file is looked for (dmc.data.otdf);
    ``fallback`` says what the command does without the file there."""
    p.add_argument("--target-dir", metavar="DIR", help="folder of the published OTDF target files (default "
                   f"$DMC_TARGET_DIR, else $DMC_HOME/targets/otdf{'; ' + fallback if fallback else ''})")


def _int_at_least(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except (TypeError, ValueError):
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value

    parse.__name__ = f"int_at_least_{minimum}"
    return parse


# argparse ``type=`` for budgets, sizes and counts (>= 1) and for seeds (>= 0): a bad value is
# refused at parse time with "argument --flag: expected an integer >= 1, got '0'" and exit code 2.
positive_int = _int_at_least(1)
non_negative_int = _int_at_least(0)
