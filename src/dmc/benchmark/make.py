"""``make_dataset``: D4RL-style datasets rolled out with the project's behaviour policies.

Only the ``random`` quality exists so far: the other qualities need the trained SAC behaviour
policies (medium, expert, the medium-replay checkpoint sequence), which are not bundled yet.
"""

from __future__ import annotations

from pathlib import Path

from dmc import __version__
from dmc.benchmark.rollout import random_policy, rollout
from dmc.data import summarize, write_hdf5
from dmc.domains import get_domain
from dmc.errors import DmcError
from dmc.paths import dmc_home

QUALITIES = {"r": "random", "m": "medium", "mr": "medium-replay", "me": "medium-expert", "e": "expert"}
# D4RL-like sizes for source data; target data is 5 trajectories (ODRL/OTDF).
SOURCE_SIZES = {"random": 1_000_000, "medium": 1_000_000, "medium-expert": 2_000_000, "expert": 1_000_000}
TARGET_EPISODES = 5


def quality_name(quality: str) -> str:
    q = QUALITIES.get(quality, quality)
    if q not in QUALITIES.values():
        raise DmcError(f"unknown quality {quality!r}; expected one of {', '.join(QUALITIES.values())} "
                       f"or {', '.join(QUALITIES)}")
    return q


def default_path(domain: str, quality: str, seed: int, size: int | None, episodes: int | None) -> Path:
    amount = f"n{size}" if size is not None else f"ep{episodes}"
    return dmc_home() / "datasets" / f"{domain}-{quality}-{amount}-s{seed}.hdf5"


def make_dataset(domain: str, quality: str, size: int | None = None, episodes: int | None = None,
                 seed: int = 0, out: "str | Path | None" = None) -> tuple[Path, dict]:
    """Roll out ``quality``'s policy in ``domain`` and write a D4RL-format HDF5 file atomically."""
    d = get_domain(domain)
    q = quality_name(quality)
    if q != "random":
        raise DmcError(f"quality {q!r} needs the bundled SAC behaviour policies, which are not in this "
                       "version yet; only 'random' can be made")
    if size is not None and episodes is not None:
        raise DmcError("give --size or --episodes, not both")
    if size is None and episodes is None:
        if d.shift == "source":
            size = SOURCE_SIZES[q]
        else:
            episodes = TARGET_EPISODES
    if (size is not None and size <= 0) or (episodes is not None and episodes <= 0):
        raise DmcError("--size and --episodes must be positive")
    data = rollout(d, random_policy(d.action_dim), size=size, episodes=episodes, seed=seed)
    path = Path(out) if out is not None else default_path(d.name, q, seed, size, episodes)
    meta = {"policy": "random", "domain": d.name, "quality": q, "seed": seed, "dmc_version": __version__}
    write_hdf5(data, path, metadata=meta)
    return path, summarize(data.replace(metadata=meta, origin=str(path)))
