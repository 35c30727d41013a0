"""Made datasets in the same bytes on every x86-64 machine: rollouts on one set of OpenBLAS kernels.

The behaviour policies run in NumPy float32, and NumPy's matrix products go to OpenBLAS, which picks
its kernels by CPU at load time (Haswell on AVX2 machines, SkylakeX on AVX-512 ones, or whatever
``OPENBLAS_CORETYPE`` says). Two kernels round a product's last bit differently, and along a
1000-step MuJoCo trajectory that bit becomes another trajectory: the same ``dmc data make`` gave
hopper's medium source e5631e9b… on an Intel Xeon and ca2f4b44… on an AMD EPYC, and a run folder
started on one could not resume on the other (its ``run.json`` holds the source's sha256).

So a dataset is rolled out on the reference kernels, ``Haswell`` (every AVX2 CPU runs them): in this
process where it is already on them, else in a child process started with ``OPENBLAS_CORETYPE=Haswell``
(OpenBLAS reads it only when it loads). NumPy's own SIMD loops (``tanh``, ``exp``) were measured not
to change the bytes between AVX2 and AVX-512 machines, so they are left as they are.

``DMC_DATASET_KERNELS=native`` rolls out on this process's own kernels instead (what dmc did before):
where those are not the reference, the cached file gets its own name (``…-native-<kernels>.hdf5``), so
the two never mix. Off x86-64, or without OpenBLAS under NumPy, there is no reference: native.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from dmc.errors import DmcError

REFERENCE = "Haswell"
SWITCH = "DMC_DATASET_KERNELS"
MODES = ("reference", "native")


def mode() -> str:
    """``reference`` (the default) or ``native``, from $DMC_DATASET_KERNELS."""
    value = os.environ.get(SWITCH, "reference").strip().lower() or "reference"
    if value not in MODES:
        raise DmcError(f"${SWITCH}={os.environ[SWITCH]!r}: expected one of {', '.join(MODES)} "
                       f"(reference: the same dataset bytes on every machine; native: this CPU's own kernels)")
    return value


@functools.cache  # chosen when OpenBLAS loads, so one look-up per process (default_path asks at every call)
def openblas_kernels() -> str | None:
    """The kernels NumPy's OpenBLAS runs in this process (e.g. 'Haswell', 'SkylakeX'); None without one."""
    import numpy  # noqa: F401  (OpenBLAS is loaded with NumPy; threadpoolctl lists what is loaded)
    from threadpoolctl import threadpool_info

    found = [i.get("architecture") for i in threadpool_info() if i.get("internal_api") == "openblas"]
    return found[0] if found else None


def has_reference() -> bool:
    """Whether this machine has the reference at all (x86-64 with NumPy on OpenBLAS)."""
    return platform.machine().lower() in ("x86_64", "amd64") and openblas_kernels() is not None


def on_reference() -> bool:
    return openblas_kernels() == REFERENCE


def cache_suffix() -> str:
    """'' for a dataset in the reference bytes (or where there is no reference); ``-native-<kernels>``
    for one made with ``native`` on other kernels, so its cached file never stands in for the reference."""
    if mode() == "native" and has_reference() and not on_reference():
        return f"-native-{openblas_kernels().lower()}"
    return ""


def needs_child() -> bool:
    """Whether ``make_dataset`` must roll out in a child process on the reference kernels."""
    return mode() == "reference" and has_reference() and not on_reference()


def make_in_child(domain: str, quality: str, size: int | None, episodes: int | None, seed: int, out: Path,
                  progress: bool = False) -> dict:
    """``make_dataset`` in a child process on the reference kernels; returns its summary.

    The child writes ``out`` atomically as the parent would, and ends with its parent (a killed
    ``dmc run`` leaves no child behind writing the same file as the rerun's child)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".kernels-") as tmp:
        summary, error = Path(tmp) / "summary.json", Path(tmp) / "error.txt"
        args = {"domain": domain, "quality": quality, "size": size, "episodes": episodes, "seed": seed,
                "out": str(out), "summary": str(summary), "error": str(error), "progress": progress}
        env = {**os.environ, "OPENBLAS_CORETYPE": REFERENCE, SWITCH: "reference"}
        # stdout and stderr pass through: the child's progress bars show as the parent's would
        proc = subprocess.run([sys.executable, "-m", "dmc.behavior.child", json.dumps(args)], env=env)
        if proc.returncode != 0 or not summary.exists():
            why = error.read_text().strip() if error.exists() else "see its output above"
            raise DmcError(f"making {out} on the reference kernels ({REFERENCE}) in a child process failed "
                           f"(exit {proc.returncode}): {why}")
        return json.loads(summary.read_text())
