"""``make bench``: the update, diffusion and k-NN benchmarks of BENCHMARKS.md, one after another.

Each script runs in its own process (so one's threads and compiled programs do not slow the next)
with the command BENCHMARKS.md quotes; their JSON lands in ``bench/out/``. Run on a quiet machine.
The OT benchmark and the whole-run timings are left out: they take an hour or more here.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
COMMANDS = [
    ("iql", ["bench_iql.py", "--steps", "1000", "--threads", "2"]),
    ("iql-seeds", ["bench_iql.py", "--steps", "1000", "--seeds", "3"]),
    ("diffusion", ["bench_diffusion.py", "--widths", "256", "512", "1024", "--seconds", "2", "--sample-batch", "1024"]),
    ("knn", ["bench_knn.py", "--conditional", "--conditional-nprobe-factor", "2", "--alternatives"]),
]


def main() -> int:
    out = HERE / "out"
    out.mkdir(exist_ok=True)
    failed = []
    for name, args in COMMANDS:
        print(f"== {name}: python bench/{' '.join(args)}", flush=True)
        res = subprocess.run([sys.executable, str(HERE / args[0]), *args[1:]], capture_output=True, text=True)
        (out / f"{name}.txt").write_text(res.stdout + res.stderr)
        print(res.stdout[-4000:], flush=True)
        if res.returncode:
            failed.append(name)
            print(res.stderr[-2000:], file=sys.stderr)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
