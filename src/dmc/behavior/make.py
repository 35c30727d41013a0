"""``make_dataset``: D4RL-style datasets rolled out with the project's bundled behaviour policies.

Source qualities follow D4RL (random / medium / expert 1M, medium-expert = medium + expert 50/50,
medium-replay = rollouts of the checkpoint sequence from random to medium); target qualities follow
ODRL/OTDF (5 trajectories; medium-expert = 2 medium + 3 expert). Actions are sampled from the
stochastic policy, as D4RL did.
"""

from __future__ import annotations

from pathlib import Path

from dmc import __version__
from dmc.behavior.kernels import cache_suffix, make_in_child, needs_child
from dmc.behavior.policies import WEIGHTS, load_policy, policy_revision, replay_revision, replay_sequence
from dmc.behavior.rollout import random_policy, rollout
from dmc.data import concatenate, summarize, write_hdf5, write_npz
from dmc.data.qualities import QUALITIES
from dmc.domains import get_domain
from dmc.errors import DmcError
from dmc.paths import dmc_home

# D4RL-like sizes for source data; target data is 5 trajectories (ODRL/OTDF).
SOURCE_SIZES = {"random": 1_000_000, "medium": 1_000_000, "medium-expert": 2_000_000, "expert": 1_000_000}
TARGET_EPISODES = 5
REPLAY_SIZES = {"hopper": 400_000, "walker2d": 300_000, "halfcheetah": 200_000, "ant": 300_000}
NUM_ENVS = 8
# Bumped when the contents made for the same arguments change, so that a cached file made by older
# code is not reused: v2 marks each episode cut off by the end of a --size collection as a timeout
# (v1 files glued up to NUM_ENVS - 1 unfinished episodes together at the end); v3 is made in the
# mujoco210 physics the published data came from (v2: the installed MuJoCo's; "<domain>@native" still is).
DATASET_VERSION = "v3"
OUT_FORMATS = {".hdf5": "hdf5", ".h5": "hdf5", ".npz": "npz"}


def quality_name(quality: str) -> str:
    q = QUALITIES.get(quality, quality)
    if q not in QUALITIES.values():
        raise DmcError(f"unknown quality {quality!r}; expected one of {', '.join(QUALITIES.values())} "
                       f"or {', '.join(QUALITIES)}")
    return q


def default_path(domain: str, quality: str, seed: int, size: int | None, episodes: int | None) -> Path:
    """Cache path of a made dataset; the amount is resolved first so the CLI and pipeline agree."""
    size, episodes = resolve_amount(domain, quality, size, episodes)
    amount = f"n{size}" if size is not None else f"ep{episodes}"
    rev = weights_revision(domain, quality)
    weights = f"-r{rev}" if rev else ""
    kernels = cache_suffix()  # '' for the reference bytes; a native file on other kernels is named apart
    return dmc_home() / "datasets" / f"{domain}-{quality}-{amount}-s{seed}-{DATASET_VERSION}{weights}{kernels}.hdf5"


def weights_revision(domain: str, quality: str) -> int | None:
    """The card revision of the bundled policies ``quality`` rolls out, where they were re-picked
    (revision > 1); None for revision 1 or no policy (random), whose names and bytes stay as they were."""
    rev = replay_revision(domain) if quality_name(quality) == "medium-replay" else policy_revision(domain)
    return rev if rev > 1 and policies_needed(domain, quality) else None


def out_format(out: "str | Path") -> str:
    """'hdf5' or 'npz' as the output file's extension names; a DmcError for anything else."""
    p = Path(out)
    if p.is_dir():
        raise DmcError(f"--out {out}: is a folder; expected a file name ending in .hdf5, .h5 or .npz")
    if p.parent.exists() and not p.parent.is_dir():
        raise DmcError(f"--out {out}: {p.parent} is a file, not a folder")
    fmt = OUT_FORMATS.get(p.suffix)
    if fmt is None:
        raise DmcError(f"--out {out}: unknown extension {p.suffix or '(none)'!r}; expected .hdf5, .h5 (HDF5) "
                       f"or .npz")
    return fmt


def resolve_amount(domain: str, quality: str, size: int | None, episodes: int | None):
    """(size, episodes) to collect: the given one, or D4RL's size (source) / ODRL's 5 episodes (target)."""
    d = get_domain(domain)
    q = quality_name(quality)
    if size is not None and episodes is not None:
        raise DmcError("give --size or --episodes, not both")
    if size is None and episodes is None:
        if d.shift == "source":
            size = REPLAY_SIZES[d.robot.name] if q == "medium-replay" else SOURCE_SIZES[q]
        else:
            episodes = TARGET_EPISODES
    if (size is not None and size <= 0) or (episodes is not None and episodes <= 0):
        raise DmcError("--size and --episodes must be positive")
    return size, episodes


def policies_needed(domain: str, quality: str) -> list[str]:
    """The bundled policies (``expert``, ``medium``, ``replay_NN``) that making ``quality`` in ``domain``
    rolls out; empty for random; ``["replay_*"]`` for a medium-replay without a bundled sequence."""
    d = get_domain(domain)
    q = quality_name(quality)
    if q == "random":
        return []
    if q == "medium-expert":
        return ["medium", "expert"]
    if q == "medium-replay":
        return replay_sequence(d.name) or ["replay_*"]
    return [q]


def can_make(domain: str, quality: str) -> bool:
    """Whether the bundled behaviour policies can make ``quality`` data in ``domain`` here."""
    d = get_domain(domain)
    return all((WEIGHTS / d.key / f"{w}.safetensors").is_file() for w in policies_needed(d.name, quality))


def _policy_id(domain, which: str) -> str:
    return "random" if which == "random" else f"{get_domain(domain).name}/{which}"


def _collect(domain, which, size, episodes, seed, progress=False):
    policy = random_policy(get_domain(domain).action_dim) if which == "random" else load_policy(domain, which)
    return rollout(domain, policy, size=size, episodes=episodes, seed=seed, num_envs=1 if episodes else NUM_ENVS,
                   progress=f"{get_domain(domain).name} {which}" if progress else None)


def _split(total: int, parts: int) -> list[int]:
    return [total // parts + (i < total % parts) for i in range(parts)]


def collect(domain: str, quality: str, size: int | None, episodes: int | None, seed: int,
            progress: bool = False):
    """Roll out ``quality`` in ``domain``; returns (transitions, policy ids). ``progress``: a bar per policy."""
    d = get_domain(domain)
    if quality in ("random", "medium", "expert"):
        return _collect(d, quality, size, episodes, seed, progress), [_policy_id(d, quality)]
    if quality == "medium-expert":
        if size is not None:
            a, b = _split(size, 2)
            parts = [_collect(d, "medium", a, None, seed, progress),
                     _collect(d, "expert", b, None, seed + 1, progress)]
        else:
            n_med = round(episodes * 2 / 5)
            parts = [_collect(d, "medium", None, n_med, seed, progress),
                     _collect(d, "expert", None, episodes - n_med, seed + 1, progress)]
        return concatenate(parts), [_policy_id(d, "medium"), _policy_id(d, "expert")]
    # medium-replay: equal shares of the checkpoint sequence, in training order
    seq = replay_sequence(d.name)
    if not seq:
        raise DmcError(f"no bundled medium-replay checkpoint sequence for {d.name} (source domains only)")
    if size is None:
        shares = [(None, e) for e in _split(episodes, len(seq))]
    else:
        shares = [(n, None) for n in _split(size, len(seq))]
    parts = [_collect(d, w, n, e, seed + i, progress) for i, (w, (n, e)) in enumerate(zip(seq, shares)) if (n or e)]
    return concatenate(parts), [_policy_id(d, w) for w in seq]


def make_dataset(domain: str, quality: str, size: int | None = None, episodes: int | None = None,
                 seed: int = 0, out: "str | Path | None" = None, progress: bool = False) -> tuple[Path, dict]:
    """Roll out ``quality``'s policy in ``domain`` and write it atomically with D4RL key names.

    ``out`` ending in ``.hdf5``/``.h5`` gives a D4RL-format HDF5 file, ``.npz`` a NumPy archive
    (both read back by ``dmc.data.load``); any other name is refused before anything is collected.
    The rollouts run on the reference OpenBLAS kernels (``dmc.behavior.kernels``), so the same
    arguments give the same bytes on every x86-64 machine; ``DMC_DATASET_KERNELS=native`` does not.
    ``progress``: a progress bar on stderr while the policies roll out.
    """
    d = get_domain(domain)
    q = quality_name(quality)
    if seed < 0:
        raise DmcError(f"seed {seed}: expected an integer >= 0")
    size, episodes = resolve_amount(d.name, q, size, episodes)
    path = Path(out) if out is not None else default_path(d.name, q, seed, size, episodes)
    fmt = out_format(path)
    if needs_child():  # this process is on other kernels than the reference: roll out where it is
        return path, make_in_child(d.name, q, size, episodes, seed, path, progress)
    data, policies = collect(d.name, q, size, episodes, seed, progress)
    meta = {"policy": ",".join(policies), "domain": d.name, "quality": q, "seed": seed,
            "dmc_version": __version__, "dataset_version": DATASET_VERSION}
    if rev := weights_revision(d.name, q):
        meta["policy_revision"] = rev
    if fmt == "npz":
        write_npz(data, path, metadata=meta)
    else:
        write_hdf5(data, path, metadata=meta)
    return path, summarize(data.replace(metadata=meta, origin=str(path)))
