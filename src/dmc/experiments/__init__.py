"""Tasks, profiles, algorithms, the staged and cached pipeline.

The names are imported on first use (PEP 562), so ``dmc tasks`` and other light commands that only
need ``dmc.experiments.tasks`` do not pay for JAX and Flax (seconds) on start."""

from importlib import import_module

_WHERE = {
    "ALGOS": "algos", "Algo": "algos", "get_algo": "algos",
    "run": "pipeline", "run_seeds": "pipeline", "profile_with": "pipeline",
    "PROFILES": "profiles", "RunProfile": "profiles", "get_run_profile": "profiles",
    "Task": "tasks", "paper_tasks": "tasks", "parse_task": "tasks",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'dmc.experiments' has no attribute {name!r}")
    value = getattr(import_module(f"dmc.experiments.{_WHERE[name]}"), name)
    globals()[name] = value
    return value
