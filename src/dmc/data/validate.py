"""Checks of a dataset against the task it is given for, before anything is trained on it.

``check_for_domain`` raises ``DmcError`` for what cannot be intended (another robot's data, source
and target swapped, too few rows to learn from) and returns warnings for what may be intended
(actions outside the bounds, fewer rows than one batch). ``check_same_robot`` refuses a pair of
datasets of two robots.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from dmc.data.transitions import Transitions
from dmc.domains import DOMAINS, Domain, get_domain
from dmc.errors import DmcError

# Fewer rows than this cannot be meant as a dataset to learn from: the k-NN gap needs k (5)
# neighbours in it and every batch would repeat a handful of rows. Fewer rows than one batch
# (but at least this many) only warns: sampling with replacement still works.
MIN_ROWS = 10
# Actions beyond the bounds by more than this count as outside (float32 rounding stays inside).
ACTION_TOLERANCE = 1e-4
ROLES = ("source", "target")


@functools.lru_cache(maxsize=None)
def action_bounds(domain: str) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of ``domain``'s action space, read from its environment (built once per name)."""
    from dmc.domains import make_env

    env = make_env(domain)
    try:
        return (np.asarray(env.action_space.low, dtype=np.float64).copy(),
                np.asarray(env.action_space.high, dtype=np.float64).copy())
    finally:
        env.close()


def _name(data: Transitions, path) -> str:
    return str(path if path is not None else (data.origin or "<in memory>"))


def _robots_with(obs_dim: int, action_dim: int) -> list[str]:
    return sorted({d.robot.name for d in DOMAINS.values() if (d.obs_dim, d.action_dim) == (obs_dim, action_dim)})


def metadata_domain(data: Transitions) -> "Domain | None":
    """The domain the file says it was made in (``metadata/domain``), if it names a known one."""
    name = data.metadata.get("domain")
    if isinstance(name, bytes):
        name = name.decode()
    if not isinstance(name, str) or name not in DOMAINS:
        return None
    return DOMAINS[name]


def _fmt_bounds(x: np.ndarray) -> str:
    return f"{x[0]:g}" if np.all(x == x[0]) else "[" + ", ".join(f"{v:g}" for v in x) + "]"


def check_for_domain(data: Transitions, path: "str | os.PathLike | None", domain: "str | Domain", role: str,
                     batch_size: int | None = None, min_rows: int = MIN_ROWS) -> list[str]:
    """Check ``data`` (read from ``path``) as the ``role`` ("source" or "target") data of ``domain``.

    Raises ``DmcError`` naming the file when
      - its observation/action widths are not ``domain``'s (another robot's data);
      - its ``metadata/domain`` names another domain: the other role's domain of the same robot
        (source and target swapped), another robot, or another shift;
      - it has fewer than ``min_rows`` rows (default ``MIN_ROWS`` = 10).
    Returns warnings (strings) when
      - actions lie outside the domain's action bounds by more than ``ACTION_TOLERANCE`` (D4RL data
        are clipped, so this may be intended; the count and the largest |a| are given);
      - it has fewer rows than ``batch_size`` (batches then repeat rows; sampling still works);
      - its ``metadata["physics"]`` is not ``domain``'s (a Minari dataset of a stock Gymnasium
        environment is ``native``, the default domains ``mujoco210``: the same robot, other dynamics);
      - rows are both a terminal and a timeout (one of the two marks is wrong);
      - with no ``metadata/domain``, its rows step like another robot of the same widths
        (``_steps_like_another_robot``: HalfCheetah's file given for a Walker2d task).
    """
    d = get_domain(domain)
    if role not in ROLES:
        raise DmcError(f"role {role!r}: expected one of {', '.join(ROLES)}")
    name = _name(data, path)
    warnings: list[str] = []

    if (data.obs_dim, data.action_dim) != (d.obs_dim, d.action_dim):
        robots = _robots_with(data.obs_dim, data.action_dim)
        guess = f" (the widths of {' or '.join(robots)})" if robots else ""
        raise DmcError(f"{name}: {role} data has observation width {data.obs_dim} and action width "
                       f"{data.action_dim}{guess}, but {d.name} has {d.obs_dim} and {d.action_dim}: "
                       "data of another robot?")

    made_in = metadata_domain(data)
    if made_in is not None and made_in.key != d.key:  # another robot or shift (the physics may differ)
        if made_in.robot.name != d.robot.name:
            raise DmcError(f"{name}: metadata/domain says it was made in {made_in.name}, but the {role} "
                           f"domain is {d.name}: data of another robot")
        if (made_in.shift == "source") != (d.shift == "source"):
            other = "source" if made_in.shift == "source" else "target"
            raise DmcError(f"{name}: metadata/domain says it was made in {made_in.name} ({other} data), but it "
                           f"is given as the {role} data of {d.name}: source and target look swapped")
        raise DmcError(f"{name}: metadata/domain says it was made in {made_in.name}, but the {role} domain "
                       f"is {d.name}: another shift of {d.robot.name}")

    physics = data.metadata.get("physics")
    if isinstance(physics, str) and physics != d.physics:
        warnings.append(f"{name}: {role} data was made in {physics} physics, but {d.name} has {d.physics} physics "
                        f"(its one-step dynamics differ); {d.key}@{physics} is the domain of that physics")

    n = len(data)
    if n < min_rows:
        raise DmcError(f"{name}: {role} data has {n} row{'s' if n != 1 else ''}; expected at least {min_rows} "
                       "to learn from")
    if batch_size is not None and n < batch_size:
        warnings.append(f"{name}: {role} data has {n} rows, fewer than one batch of {batch_size}; "
                        "batches will repeat rows")

    both = (data.terminals > 0) & (data.timeouts > 0)
    if both.any():
        warnings.append(f"{name}: {int(both.sum())} of {n} {role} rows (the first is row {int(np.argmax(both))}) are "
                        "both a terminal and a timeout; a terminal stops the value there, a timeout only ends the "
                        "episode, so one of the two marks is wrong")
    if made_in is None:  # the file does not say its robot, and the widths may be another's too
        warnings += _steps_like_another_robot(data, name, role, d)

    low, high = action_bounds(d.name)
    a = data.actions
    outside = np.any((a < low - ACTION_TOLERANCE) | (a > high + ACTION_TOLERANCE), axis=1)
    if outside.any():
        k = int(outside.sum())
        warnings.append(f"{name}: {k} of {n} {role} actions lie outside {d.name}'s action bounds "
                        f"[{_fmt_bounds(low)}, {_fmt_bounds(high)}] (max |a| {float(np.abs(a).max()):.4g}); "
                        "D4RL data are clipped to the bounds, check this is intended")
    return warnings


ROBOT_SAMPLE = 64  # rows stepped to tell two robots of the same widths apart (milliseconds)


def _steps_like_another_robot(data: Transitions, name: str, role: str, d: Domain) -> list[str]:
    """A warning where another robot has ``d``'s widths (Walker2d and HalfCheetah: 17 and 6) and the rows'
    one-step error under it is less than a tenth of the error under ``d``: the data are that robot's.

    Why the dynamics: the widths and a file without ``metadata/domain`` cannot tell the two robots apart, and
    the error of the wrong robot is ~3.5 against ~1e-7 (own domain) or ~5e-2 (another shift)."""
    from dmc.data.check import one_step_errors

    others = [o for o in DOMAINS.values() if o.robot.name != d.robot.name and o.shift == "source"
              and o.physics == d.physics and (o.obs_dim, o.action_dim) == (d.obs_dim, d.action_dim)]
    if not others:
        return []
    index = np.unique(np.linspace(0, len(data) - 1, ROBOT_SAMPLE).astype(int))
    own = float(np.median(one_step_errors(data, d, index)))
    warnings = []
    for other in others:
        err = float(np.median(one_step_errors(data, other, index)))
        if err < 0.1 * own:
            warnings.append(f"{name}: the {role} rows step like {other.robot.name}, not {d.robot.name} (median "
                            f"one-step error {err:.2g} under {other.name}, {own:.2g} under {d.name}): "
                            f"{other.robot.name}'s data for a {d.robot.name} task?")
    return warnings


def check_pair(source_path, target_path, source: "Transitions | None" = None,
               target: "Transitions | None" = None) -> list[str]:
    """Warnings for a source and a target that are one dataset: the same file (a link or a hard link too)
    or, where the data are given, the same rows. Why only a warning: a run on one dataset as both is a
    sanity check someone may mean, but a slip of ``--target`` gives a gap of zero and a plausible record."""
    s, t = _name(source, source_path), _name(target, target_path)
    try:
        same = source_path is not None and target_path is not None and os.path.samefile(source_path, target_path)
    except (OSError, TypeError):  # not a file (minari:ID), or missing: the loaders say so
        same = False
    if same:
        return [f"{t}: the target is the same file as the source {s}; the two domains' data are one dataset"]
    if source is not None and target is not None and len(source) == len(target) and \
            all(np.array_equal(getattr(source, k), getattr(target, k)) for k in ("observations", "actions",
                                                                                   "next_observations")):
        return [f"{t}: the target has the same rows as the source {s}; the two domains' data are one dataset"]
    return []


def check_same_robot(source: Transitions, target: Transitions, source_path=None, target_path=None) -> None:
    """Raise ``DmcError`` unless both datasets are of one robot: equal widths and, where both files
    name their domain in ``metadata/domain``, the same robot."""
    s, t = _name(source, source_path), _name(target, target_path)
    if (source.obs_dim, source.action_dim) != (target.obs_dim, target.action_dim):
        raise DmcError(f"source and target dims differ: {s} has observations {source.obs_dim}, actions "
                       f"{source.action_dim}; {t} has observations {target.obs_dim}, actions "
                       f"{target.action_dim} (data of two robots?)")
    ds, dt = metadata_domain(source), metadata_domain(target)
    if ds is not None and dt is not None and ds.robot.name != dt.robot.name:
        raise DmcError(f"source and target are of two robots: metadata/domain of {s} is {ds.name}, "
                       f"of {t} is {dt.name}")
