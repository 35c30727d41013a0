"""Tasks: <robot>-<shift>-<source quality>-<target quality>, e.g. hopper-gravity-m-me (72 in the paper)."""

from __future__ import annotations

from dataclasses import dataclass

from dmc.domains import ROBOTS, get_domain
from dmc.errors import DmcError

QUALITY_SHORT = {"r": "random", "m": "medium", "mr": "medium-replay", "me": "medium-expert", "e": "expert"}
SHORT_OF = {v: k for k, v in QUALITY_SHORT.items()}
SOURCE_QUALITIES = ("m", "mr", "me")
TARGET_QUALITIES = ("m", "me", "e")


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
        if q not in QUALITY_SHORT:
            raise DmcError(f"task {name!r}: unknown {role} quality {q!r}; expected one of {', '.join(QUALITY_SHORT)}")
    return Task(robot, shift, QUALITY_SHORT[sq], QUALITY_SHORT[tq])


def paper_tasks() -> list[Task]:
    return [parse_task(f"{r}-{s}-{sq}-{tq}") for r in ROBOTS for s in ("gravity", "kinematic")
            for sq in SOURCE_QUALITIES for tq in TARGET_QUALITIES]
