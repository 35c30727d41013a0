"""The ``dmc`` command: a thin layer over the Python API.

Each command module exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int``. User errors (``DmcError``) and the environment's (``OSError``: a full disk, a
read-only folder) print on one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from dmc import __version__, compile_cache
from dmc.errors import DmcError, os_error_line

# Modules whose ``register`` adds subcommands, in the order ``dmc --help`` lists them.
COMMAND_MODULES = ["dmc.commands.domains", "dmc.commands.data", "dmc.commands.tasks", "dmc.commands.run",
                   "dmc.commands.sweep",
                   "dmc.commands.eval",
                   "dmc.commands.demo",
                   "dmc.commands.gap",
                   "dmc.commands.diffuse", "dmc.commands.report"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dmc", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"dmc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    compile_cache.enable()  # before anything compiles; its workers and children inherit it
    try:
        return int(args.func(args) or 0)
    except DmcError as e:
        print(f"dmc {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the environment: a full disk, a read-only folder, a name too long for it
        print(f"dmc {args.command}: error: {os_error_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
