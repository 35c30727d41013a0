"""Minari datasets (needs the optional extra: ``pip install dmc[minari]``): a local folder, or
``minari:ID`` (e.g. ``minari:mujoco/hopper/medium-v0``), found through Minari's own API in its
datasets root ($MINARI_DATASETS_PATH, default ~/.minari/datasets). Minari's MuJoCo datasets are
made on the same v5 environments as our domains, in the installed MuJoCo's physics (``native``),
not the mujoco210 physics the published data and dmc's default domains have: a read dataset's
``metadata["physics"]`` says which, and ``check_for_domain`` warns where they differ. dmc never
downloads a dataset itself.

``write_minari`` writes a dataset the other way (``dmc data make --out minari:ID``): one Minari
episode per episode of the data, its env the domain's Gymnasium id (``dmc/<domain>-v0``), the
domain's physics and the data's own metadata in the dataset's metadata, so it reads back equal."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dmc.data.transitions import DatasetError, Transitions

# the metadata keys write_minari adds (Minari keeps them in the dataset's metadata.json)
PHYSICS_KEY, DOMAIN_KEY, METADATA_KEY = "dmc_physics", "dmc_domain", "dmc_metadata"
# Minari's own MuJoCo datasets: Gymnasium's stock environments, in the installed MuJoCo's physics
STOCK_PHYSICS = "native"


def is_minari_dir(path: Path) -> bool:
    return (path / "data" / "metadata.json").is_file() or (path / "metadata.json").is_file()


MINARI_PREFIX = "minari:"


def is_minari_spec(spec) -> bool:
    return isinstance(spec, str) and spec.startswith(MINARI_PREFIX)


def resolve_minari(spec: str) -> Path:
    """``minari:ID`` -> the dataset's local folder, or a clear error saying how to get it."""
    dataset_id = spec[len(MINARI_PREFIX):]
    if not dataset_id:
        raise DatasetError("expected minari:ID, e.g. minari:mujoco/hopper/medium-v0", spec)
    minari = _minari("reading", spec)
    from minari.storage.datasets_root_dir import get_dataset_path
    try:
        return Path(minari.load_dataset(dataset_id, download=False).spec.data_path)
    except Exception as e:  # minari raises FileNotFoundError, ValueError, ... for a dataset it lacks
        root = get_dataset_path()
        raise DatasetError(f"Minari dataset {dataset_id!r} is not in the local Minari root {root} ({e}); "
                           f"get it with: minari download {dataset_id}", spec) from None


def read_minari(path: "str | os.PathLike") -> Transitions:
    path = Path(path)
    data_dir = path / "data" if (path / "data" / "metadata.json").is_file() else path
    minari = _minari("reading", str(path))
    try:
        ds = minari.MinariDataset(data_dir)
        episodes = list(ds.iterate_episodes())
    except Exception as e:  # minari raises many types for a broken folder
        raise DatasetError(f"not a readable Minari dataset: {e}", str(path)) from None
    if not episodes:
        raise DatasetError("the dataset has no episodes", str(path))
    parts = {k: [] for k in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts",
                             "qpos", "qvel")}
    for i, ep in enumerate(episodes):
        obs = np.asarray(ep.observations)
        if obs.dtype == object or obs.ndim != 2:
            raise DatasetError(f"episode {i}: only flat Box observations are supported", str(path), "observations")
        term = np.asarray(ep.terminations, dtype=np.float32)
        trunc = np.asarray(ep.truncations, dtype=np.float32)
        trunc[-1] = max(trunc[-1], 1.0 - term[-1])
        parts["observations"].append(obs[:-1])
        parts["next_observations"].append(obs[1:])
        parts["actions"].append(np.asarray(ep.actions))
        parts["rewards"].append(np.asarray(ep.rewards))
        parts["terminals"].append(term)
        parts["timeouts"].append(trunc)
        for key in ("qpos", "qvel"):  # written by write_minari: one row per step
            if isinstance(ep.infos, dict) and key in ep.infos:
                parts[key].append(np.asarray(ep.infos[key])[:len(term)])
    arrays = {k: np.concatenate(v) if len(v) == len(episodes) else None for k, v in parts.items()}
    return Transitions(**arrays, origin=str(path), metadata=_metadata(ds))


def _minari(doing: str, where: str):
    try:
        import minari
    except ImportError:
        raise DatasetError(f"{doing} Minari datasets needs the 'minari' extra: pip install 'dmc[minari]'", where) from None
    return minari


def _metadata(ds) -> dict:
    """The data's metadata: what ``write_minari`` kept, the dataset's id, and its physics (``native``
    for a dataset on a stock Gymnasium environment; None where the env is unknown)."""
    meta = ds.storage.metadata
    out = json.loads(meta[METADATA_KEY]) if METADATA_KEY in meta else {}
    env_id = getattr(ds.spec.env_spec, "id", None) or ""
    physics = meta.get(PHYSICS_KEY) or (STOCK_PHYSICS if env_id and not env_id.startswith("dmc/") else None)
    out.update({"format": "minari", "dataset_id": ds.spec.dataset_id, "physics": physics})
    if DOMAIN_KEY in meta:
        out["domain"] = meta[DOMAIN_KEY]
    return out


def episode_bounds(data: Transitions) -> list[tuple[int, int]]:
    """[start, end) of each episode: it ends at a terminal or a timeout, or at the end of the data."""
    ends = np.flatnonzero((data.terminals > 0) | (data.timeouts > 0)) + 1
    if not len(ends) or ends[-1] != len(data):
        ends = np.append(ends, len(data))
    return list(zip(np.concatenate([[0], ends[:-1]]).tolist(), ends.tolist()))


def write_minari(data: Transitions, dataset_id: str, domain: str | None = None, force: bool = False,
                 description: str | None = None) -> Path:
    """Write ``data`` as the Minari dataset ``dataset_id`` in Minari's local root; return its folder.

    ``domain`` (default: the data's ``metadata["domain"]``) gives the env id and the physics. An
    episode cut by the end of the data is written as truncated (a Minari episode ends in one or the
    other). Refused, naming the row, where an episode's next observation is not the following row's
    observation (Minari stores one observation sequence per episode). ``force`` replaces a dataset
    of that id; without it an existing one is an error."""
    import gymnasium as gym

    from dmc.domains import get_domain

    spec = MINARI_PREFIX + dataset_id
    minari = _minari("writing", spec)
    from minari.data_collector import EpisodeBuffer
    from minari.storage.datasets_root_dir import get_dataset_path

    name = domain or data.metadata.get("domain")
    if name is None:
        raise DatasetError("the data names no domain (metadata/domain): give one (--domain)", spec)
    d = get_domain(name.decode() if isinstance(name, bytes) else str(name))
    if get_dataset_path(dataset_id).exists():
        if not force:
            raise DatasetError(f"a Minari dataset {dataset_id!r} exists in {get_dataset_path()}; --force replaces it",
                               spec)
        minari.delete_dataset(dataset_id)
    buffers = [_episode(data, i, start, end, EpisodeBuffer) for i, (start, end) in enumerate(episode_bounds(data))]
    box = gym.spaces.Box(-np.inf, np.inf, (data.obs_dim,), np.float32)
    try:
        ds = minari.create_dataset_from_buffers(
            dataset_id, buffers, env=_gym_spec(d.name), observation_space=box, algorithm_name="dmc",
            description=description or f"{d.name} ({d.physics} physics), written by dmc", data_format="hdf5")
    except ValueError as e:  # an id Minari refuses
        raise DatasetError(f"Minari refused the dataset id: {e}", spec) from None
    meta = {k: v.decode() if isinstance(v, bytes) else v for k, v in data.metadata.items()}
    ds.storage.update_metadata({PHYSICS_KEY: d.physics, DOMAIN_KEY: d.name,
                                METADATA_KEY: json.dumps(meta, default=str)})
    return Path(ds.spec.data_path).parent


def _gym_spec(domain: str):
    """The Gymnasium spec ``import dmc`` registered for ``domain`` (``dmc.gym_ids``, a sibling layer:
    found in the registry by its entry point's ``domain``, not imported)."""
    import gymnasium as gym

    import dmc  # noqa: F401  (registers the ids)

    found = [s for s in gym.registry.values() if s.id.startswith("dmc/") and (s.kwargs or {}).get("domain") == domain]
    if len(found) != 1:
        raise DatasetError(f"no single Gymnasium id registered for domain {domain!r} ({len(found)} found)")
    return found[0]


def _episode(data: Transitions, i: int, start: int, end: int, buffer_type):
    """Episode ``i`` (rows start..end-1) as a Minari episode buffer."""
    obs, nxt = data.observations[start:end], data.next_observations[start:end]
    broken = np.flatnonzero(np.any(nxt[:-1] != obs[1:], axis=1))
    if len(broken):
        raise DatasetError("next_observations differs from the next row's observations inside an episode; "
                           "a Minari episode stores one observation sequence", data.origin, "next_observations",
                           start + int(broken[0]))
    term, trunc = data.terminals[start:end] > 0, data.timeouts[start:end] > 0
    trunc[-1] = trunc[-1] or not term[-1]
    infos = {k: getattr(data, k)[start:end] for k in ("qpos", "qvel") if getattr(data, k) is not None}
    return buffer_type(id=i, observations=np.concatenate([obs, nxt[-1:]]), actions=data.actions[start:end],
                       rewards=data.rewards[start:end], terminations=term, truncations=trunc, infos=infos or None)
