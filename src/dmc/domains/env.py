"""Build Gymnasium MuJoCo v5 environments for a domain by editing the robot's stock XML."""

from __future__ import annotations

import functools
import hashlib
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym

from dmc.domains.registry import Domain, get_domain
from dmc.errors import DmcError
from dmc.paths import dmc_home, write_text_atomic


def stock_xml_path(xml_file: str) -> Path:
    import gymnasium.envs.mujoco as mj

    return Path(mj.__file__).parent / "assets" / xml_file


def _mujoco_version() -> tuple[int, ...]:
    import mujoco

    return tuple(int(x) for x in mujoco.__version__.split(".")[:3] if x.isdigit())


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def mujoco210_inertia(root: ET.Element) -> None:
    """Capsule mass and inertia as MuJoCo <= 2.1.0 computed them (2.1.1 made them exact): a capsule of
    radius r and half-length h counted as a cylinder of radius r and half-length h + r/2. Each capsule
    keeps its shape for collisions with density 0, and a non-colliding, invisible cylinder twin of the
    old size, same pose and density, carries its mass. The published data's one-step error drops from
    ~1e-2 to ~1e-7 with it for Walker2d and HalfCheetah (bench/mujoco_fidelity_floor.py)."""
    default = root.find("default/geom")
    base_density = default.get("density", "1000") if default is not None else "1000"
    for body in root.iter("body"):
        for g in list(body.findall("geom")):
            if g.get("type") != "capsule" or g.get("mass") is not None:
                continue
            r = _floats(g.get("size"))[0]
            twin = ET.SubElement(body, "geom", {"type": "cylinder", "contype": "0", "conaffinity": "0", "group": "4",
                                                "rgba": "0 0 0 0", "density": g.get("density", base_density)})
            if g.get("fromto") is not None:
                ft = _floats(g.get("fromto"))
                a, b = ft[:3], ft[3:]
                length = sum((y - x) ** 2 for x, y in zip(a, b)) ** 0.5
                u = [(y - x) / length for x, y in zip(a, b)]
                ends = [x - ui * r / 2 for x, ui in zip(a, u)] + [y + ui * r / 2 for y, ui in zip(b, u)]
                twin.set("fromto", " ".join(f"{v:.17g}" for v in ends))
                twin.set("size", f"{r:.17g}")
            else:
                twin.set("size", f"{r:.17g} {_floats(g.get('size'))[1] + r / 2:.17g}")
                for k in ("pos", "quat", "axisangle", "euler", "xyaxes", "zaxis"):
                    if g.get(k) is not None:
                        twin.set(k, g.get(k))
            g.set("density", "0")


def mujoco210_margins(root: ET.Element) -> None:
    """MuJoCo >= 3.5 adds the two geoms' margins of a contact where earlier versions took the larger;
    with one margin on every geom (hopper.xml 0.001, ant.xml 0.01) halving it gives the old contacts."""
    if _mujoco_version() < (3, 5, 0):
        return
    geoms = [e for e in root.iter("geom") if e.get("margin") is not None]
    if len({e.get("margin") for e in geoms}) > 1:
        raise DmcError("mujoco210 physics: the XML's geom margins differ, so halving them would not emulate max()")
    for e in geoms:
        e.set("margin", f"{float(e.get('margin')) / 2:.17g}")


def domain_xml(domain: "str | Domain") -> str:
    """The robot's stock XML with the domain's edits applied (gravity only; timestep kept), in the
    domain's physics (``mujoco210``: ``mujoco210_inertia`` and ``mujoco210_margins``)."""
    d = get_domain(domain)
    root = ET.parse(stock_xml_path(d.robot.xml_file)).getroot()
    if d.physics == "mujoco210":
        mujoco210_inertia(root)
        mujoco210_margins(root)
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


@functools.lru_cache(maxsize=None)
def no_mujoco_log_file() -> None:
    """Keep MuJoCo from writing ``MUJOCO_LOG.TXT`` into the current folder.

    Why: compiling HalfCheetah's and Walker2d's XML warns (``settotalmass`` is deprecated), and MuJoCo's
    default handler appends each warning to that file wherever the user stands; the warning still goes to
    stderr. A log file or a warning handler the user set is left as it is."""
    import mujoco

    if hasattr(mujoco, "MjLogConfig"):  # MuJoCo 4: the default handler's settings
        config = mujoco.MjLogConfig.get()
        if config.logto_file and config.logfile == "MUJOCO_LOG.TXT":
            config.logto_file = False
            config.set()
    elif mujoco.get_mju_user_warning() is None:  # older MuJoCo: a handler replaces the default one
        mujoco.set_mju_user_warning(lambda msg: print(f"WARNING: {msg}", file=sys.stderr, flush=True))


def make_env(domain: "str | Domain", max_episode_steps: int = 1000, **kwargs) -> gym.Env:
    """A Gymnasium v5 env for ``domain`` (e.g. ``"hopper-gravity"``) with a 1000-step time limit."""
    d = get_domain(domain)
    no_mujoco_log_file()
    xml = str(domain_xml_path(d)) if (d.gravity or d.joint_ranges or d.physics != "native") else d.robot.xml_file
    args = {**d.robot.gym_kwargs, **kwargs}
    return gym.make(d.robot.gym_id, xml_file=xml, max_episode_steps=max_episode_steps, **args)


def make_vector_env(domain: "str | Domain", num_envs: int, max_episode_steps: int = 1000) -> gym.vector.VectorEnv:
    """``num_envs`` copies in one process (evaluation is cheap per step; processes cost more)."""
    return gym.vector.SyncVectorEnv([lambda: make_env(domain, max_episode_steps) for _ in range(num_envs)])
