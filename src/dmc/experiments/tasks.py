"""Tasks: <robot>-<shift>-<source quality>-<target quality>, e.g. hopper-gravity-m-me (72 in the paper)."""

from __future__ import annotations

from dataclasses import dataclass

from dmc.data.qualities import QUALITIES, SHORT_OF
from dmc.data.qualities import SOURCE_SHORT as SOURCE_QUALITIES
from dmc.data.qualities import TARGET_SHORT as TARGET_QUALITIES
from dmc.domains import ROBOTS, get_domain
from dmc.errors import DmcError


@dataclass(frozen=True)
class Task:
    robot: str
    shift: str
    source_quality: str  # long form, e.g. "medium"
    target_quality: str

    @property
    def name(self) -> str:
        return f"{self.robot}-{self.shift}-{SHORT_OF[self.source_quality]}-{SHORT_OF[self.target_quality]}"

    @property
    def source_domain(self) -> str:
        return f"{self.robot}-source"

    @property
    def target_domain(self) -> str:
        return f"{self.robot}-{self.shift}"


@dataclass(frozen=True)
class DataTask:
    """Source and target data with no simulator: a real user's target domain is the real world.

    Its runs train and export a policy but evaluate nothing in a simulator: the record carries the
    offline diagnostics only (Q and V on the target rows, the policy's action error on the target data)."""

    name: str
    obs_dim: int | None = None  # what the files must have (--obs-dim/--act-dim), or None: read off them
    action_dim: int | None = None
    robot = None
    shift = None
    source_quality = None
    target_quality = None
    source_domain = None
    target_domain = None


def data_task(source, target, obs_dim: int | None = None, action_dim: int | None = None) -> DataTask:
    """The task of a ``dmc run --source S --target T`` without ``--task``: named ``data-<S>-<T>`` after
    the two files' stems (letters, digits, ``.`` and ``_`` kept), so its run folder says what it is."""
    import re
    from pathlib import Path

    def stem(x) -> str:
        text = str(x)
        text = text.split(":", 1)[1] if text.startswith("minari:") else Path(text).stem or Path(text).name
        return re.sub(r"[^A-Za-z0-9_.]+", "_", text).strip("._")[:40] or "data"

    for v, flag in ((obs_dim, "--obs-dim"), (action_dim, "--act-dim")):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise DmcError(f"{flag}: expected an integer >= 1, got {v!r}")
    return DataTask(f"data-{stem(source)}-{stem(target)}", obs_dim, action_dim)


def parse_task(name: str) -> Task:
    parts = name.split("-")
    if len(parts) != 4:
        raise DmcError(f"task {name!r}: expected <robot>-<shift>-<source quality>-<target quality>, "
                       "e.g. hopper-gravity-m-me")
    robot, shift, sq, tq = parts
    get_domain(f"{robot}-{shift}")
    if shift == "source":
        raise DmcError(f"task {name!r}: the target shift must be gravity or kinematic")
    for q, role in ((sq, "source"), (tq, "target")):
        if q not in QUALITIES:
            raise DmcError(f"task {name!r}: unknown {role} quality {q!r}; expected one of {', '.join(QUALITIES)}")
    return Task(robot, shift, QUALITIES[sq], QUALITIES[tq])


def paper_tasks() -> list[Task]:
    return [parse_task(f"{r}-{s}-{sq}-{tq}") for r in ROBOTS for s in ("gravity", "kinematic")
            for sq in SOURCE_QUALITIES for tq in TARGET_QUALITIES]


def task_table(target_dir=None) -> list[dict]:
    """The paper's 72 tasks with their data and whether each side is available here (JSON-ready).

    ``source``: the D4RL-style dataset spec (domain, quality, size as ``dmc.behavior.make`` resolves
    it) and whether the bundled behaviour policies can make it. ``target``: the published OTDF file and
    its status in the target folder (``dmc.data.otdf``: ``target_dir``, else $DMC_TARGET_DIR, else
    $DMC_HOME/targets/otdf): "ok" (there, right sha256), "missing" or "mismatch"."""
    from dmc.behavior.make import can_make, resolve_amount
    from dmc.data import otdf

    folder, origin = otdf.target_folder(target_dir)
    # each of the 24 files hashed once (about 0.05 s in all), not once per task
    status = {entry.name: otdf.target_status(key, target_dir) for key, entry in otdf.PUBLISHED.items()}
    rows = []
    for t in paper_tasks():
        size, _ = resolve_amount(t.source_domain, t.source_quality, None, None)
        entry = otdf.published_file(t)
        rows.append({
            "task": t.name, "robot": t.robot, "shift": t.shift,
            "source": {"domain": t.source_domain, "quality": t.source_quality, "size": size,
                       "available": can_make(t.source_domain, t.source_quality)},
            "target": {"domain": t.target_domain, "quality": t.target_quality, "file": entry.name,
                       "path": str(folder / entry.name), "folder_from": origin, "status": status[entry.name],
                       "available": status[entry.name] == "ok"},
        })
    return rows
