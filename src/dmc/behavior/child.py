"""The child process ``make_in_child`` starts: ``make_dataset`` on the reference OpenBLAS kernels.

A module of its own so that ``kernels`` (which ``make`` imports) does not import ``make`` back.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dmc.behavior.kernels import REFERENCE, SWITCH, on_reference, openblas_kernels
from dmc.errors import DmcError, os_error_line
from dmc.process import end_with_parent


def main(argv: list[str]) -> int:
    end_with_parent()  # before the slow imports: a parent killed meanwhile takes this process with it
    args = json.loads(argv[0])
    error = Path(args["error"])
    if not on_reference():
        error.write_text(f"OPENBLAS_CORETYPE={REFERENCE} did not give the reference kernels here (OpenBLAS runs "
                         f"{openblas_kernels()}); set {SWITCH}=native to make this machine's own bytes")
        return 3
    from dmc.behavior.make import make_dataset  # the slow imports, after the death signal is set
    from dmc.paths import write_text_atomic

    try:
        _, summary = make_dataset(args["domain"], args["quality"], size=args["size"], episodes=args["episodes"],
                                  seed=args["seed"], out=args["out"], progress=args.get("progress", False))
    except DmcError as e:
        error.write_text(str(e))
        return 2
    except OSError as e:  # a full disk, a read-only folder: one line for the parent to say, no traceback
        error.write_text(os_error_line(e))
        return 2
    write_text_atomic(Path(args["summary"]), json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
