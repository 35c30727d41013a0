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


def add_force(p) -> None:
    """``--force``: replace an existing output file that is not of the kind the command makes."""
    p.add_argument("--force", action="store_true", help="replace an existing output file even if it is not one "
                   "this command makes (an output that is one of the inputs is refused even so)")


def data_file_keys(path) -> set[str]:
    """The top-level names of an HDF5 or ``.npz`` file, with its metadata entries as ``metadata/NAME``; empty
    for any other file. Tells what made an existing ``--out`` file before it is replaced."""
    try:
        with open(path, "rb") as f:  # check_output has made sure it is a regular file
            head = f.read(8)
        if head == b"\x89HDF\r\n\x1a\n":
            import h5py

            with h5py.File(path, "r") as h:
                meta = h.get("metadata")
                return set(h.keys()) | ({f"metadata/{k}" for k in meta} if isinstance(meta, h5py.Group) else set())
        if head[:4] == b"PK\x03\x04":
            import numpy as np

            with np.load(path, allow_pickle=False) as z:
                keys = set(z.files)
                meta = json.loads(str(z["metadata"])) if "metadata" in keys else {}
                return keys | ({f"metadata/{k}" for k in meta} if isinstance(meta, dict) else set())
    except Exception:  # unreadable: not a file this command made
        return set()
    return set()


# What each command's output file is, for ``dmc.paths.check_output(kind=...)``.
SCORE_FILE = ("a score file (dmc gap's: arrays scores and rho)", lambda p: {"scores", "rho"} <= data_file_keys(p))
SYNTHETIC_FILE = ("a synthetic dataset (dmc diffuse's: D4RL keys and scores)",
                  lambda p: {"observations", "scores"} <= data_file_keys(p))
MADE_DATASET = ("a dataset made by dmc data make (metadata/dataset_version)",
                lambda p: "metadata/dataset_version" in (k := data_file_keys(p)) and "scores" not in k)
