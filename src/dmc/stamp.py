"""What made a record: library versions, the git commit, the machine and the thread settings.

A number read months later is only as good as what is known about how it was made; every result
record carries ``stamp()`` so two records can be told apart by more than their budgets.
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

PACKAGES = ("dmc", "jax", "jaxlib", "flax", "optax", "mujoco", "gymnasium", "faiss-cpu", "numpy", "h5py")
THREAD_VARS = ("XLA_FLAGS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "XLA_PYTHON_CLIENT_MEM_FRACTION", "XLA_PYTHON_CLIENT_PREALLOCATE")


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    repo = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _cpuinfo(key: str) -> str | None:
    """The first ``key`` line of /proc/cpuinfo (None off Linux)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(key):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _cpu_model() -> str:
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def _cpu_simd() -> str | None:
    """The CPU's vector extensions: XLA compiles for them, so two CPUs of one name (a virtual "AMD EPYC")
    with and without AVX-512 round the same run differently."""
    flags = _cpuinfo("flags")
    return None if flags is None else " ".join(sorted(f for f in flags.split() if f.startswith(("avx", "fma", "amx"))))


@functools.lru_cache(maxsize=1)
def _static() -> dict:
    commit = _git("rev-parse", "HEAD")
    dirty = None if commit is None else bool(_git("status", "--porcelain", "--untracked-files=no"))
    return {"versions": {p: _version(p) for p in PACKAGES}, "git_commit": commit, "git_dirty": dirty,
            "python": platform.python_version(), "cpu": _cpu_model(), "cpu_simd": _cpu_simd(),
            "cpu_count": os.cpu_count()}


def stamp() -> dict:
    """Versions, git commit and dirty flag (None outside a checkout), CPU, devices, thread settings."""
    import jax

    out = dict(_static())
    out["devices"] = sorted({f"{d.platform}:{getattr(d, 'device_kind', '')}" for d in jax.devices()})
    out["affinity"] = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    out["threads"] = {k: os.environ[k] for k in THREAD_VARS if k in os.environ}
    return out
