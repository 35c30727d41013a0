"""Build Gymnasium MuJoCo v5 environments for a domain by editing the robot's stock XML."""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym

from dmc.domains.registry import Domain, get_domain
from dmc.errors import DmcError
from dmc.paths import dmc_home, write_text_atomic


def stock_xml_path(xml_file: str) -> Path:
    import gymnasium.envs.mujoco as mj

    return Path(mj.__file__).parent / "assets" / xml_file


def domain_xml(domain: "str | Domain") -> str:
    """The robot's stock XML with the domain's edits applied (gravity only; timestep kept)."""
    d = get_domain(domain)
    root = ET.parse(stock_xml_path(d.robot.xml_file)).getroot()
    if d.gravity is not None:
        option = root.find("option")
        if option is None:
            option = ET.SubElement(root, "option")
        option.set("gravity", " ".join(f"{g:g}" for g in d.gravity))
    for jr in d.joint_ranges:
        joint = root.find(f".//joint[@name='{jr.joint}']")
        if joint is None:
            raise DmcError(f"{d.robot.xml_file}: joint {jr.joint!r} not found for domain {d.name}")
        joint.set("range", f"{jr.low:g} {jr.high:g}")
    return ET.tostring(root, encoding="unicode")


def domain_xml_path(domain: "str | Domain") -> Path:
    """Write the edited XML once into the cache, named by its content, and return its path."""
    d = get_domain(domain)
    text = domain_xml(d)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = dmc_home() / "xml" / f"{d.name}-{digest}.xml"
    if not path.exists():
        write_text_atomic(path, text)
    return path


def make_env(domain: "str | Domain", max_episode_steps: int = 1000, **kwargs) -> gym.Env:
    """A Gymnasium v5 env for ``domain`` (e.g. ``"hopper-gravity"``) with a 1000-step time limit."""
    d = get_domain(domain)
    xml = str(domain_xml_path(d)) if (d.gravity or d.joint_ranges) else d.robot.xml_file
    args = {**d.robot.gym_kwargs, **kwargs}
    return gym.make(d.robot.gym_id, xml_file=xml, max_episode_steps=max_episode_steps, **args)


def make_vector_env(domain: "str | Domain", num_envs: int, max_episode_steps: int = 1000) -> gym.vector.VectorEnv:
    """``num_envs`` copies in one process (evaluation is cheap per step; processes cost more)."""
    return gym.vector.SyncVectorEnv([lambda: make_env(domain, max_episode_steps) for _ in range(num_envs)])
