"""JAX's persistent compilation cache, under ``$DMC_HOME/jax-cache`` unless switched off.

Why: a run compiles its learner chunk, its evaluation actor and its diffusion sampler; a further seed, a
resumed run, another task with the same widths or a test that builds the same update again would compile
the same programs. With the cache they load the executable XLA wrote the first time, which is the same
program, so no number changes (``tests/test_compile_cache.py`` checks a run bitwise with and without it).

``DMC_COMPILE_CACHE``: unset = ``$DMC_HOME/jax-cache``; ``0``/``off`` = no cache; anything else = that
folder. A ``JAX_COMPILATION_CACHE_DIR`` the user set is left as it is.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from dmc.errors import DmcError
from dmc.paths import dmc_home

OFF = {"0", "off", "false", "no"}
MAX_BYTES = 2 << 30  # the cache evicts its least recently used entries past this size


def cache_dir() -> Path | None:
    """The folder the cache is (to be) kept in, or None where it is switched off."""
    setting = os.environ.get("DMC_COMPILE_CACHE", "").strip()
    if setting.lower() in OFF:
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    return Path(setting).expanduser().absolute() if setting else dmc_home() / "jax-cache"


def enable(min_compile_seconds: float = 0.0) -> Path | None:
    """Point JAX at the cache folder, caching every program that took ``min_compile_seconds`` or more
    to compile (0: all of them; a small entry loads in about a millisecond). Returns the folder.

    Set as environment variables, so a process that has not imported JAX yet stays light and the
    processes it starts (sweep workers, dataset children) use the same cache; where JAX is imported
    already its config is updated too. JAX decides at a process's first compilation whether a cache is
    used, so call this before anything compiles."""
    try:
        folder = cache_dir()
    except DmcError:  # a bad DMC_HOME: no cache; the stage that needs DMC_HOME says what is wrong
        return None
    if folder is None:
        return None
    settings = {"JAX_COMPILATION_CACHE_DIR": str(folder),
                "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": str(min_compile_seconds),
                "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
                "JAX_COMPILATION_CACHE_MAX_SIZE": str(MAX_BYTES)}
    for key, value in settings.items():
        os.environ.setdefault(key, value)
    if "jax" in sys.modules:
        import jax

        for key in settings:
            name = key.lower()
            current = getattr(jax.config, name)
            value = type(current)(os.environ[key]) if current is not None else os.environ[key]
            jax.config.update(name, value)
    return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
