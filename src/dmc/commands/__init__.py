"""CLI subcommands. Each module has ``register(subparsers)``; the work lives in the Python API."""

from __future__ import annotations

import json


def print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=float))
