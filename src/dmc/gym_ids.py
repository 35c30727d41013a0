"""The 12 domains as Gymnasium ids, so the field's ``gym.make`` reaches them after ``import dmc``:

    gym.make("dmc/hopper-gravity-v0")          # mujoco210 physics (the published data's)
    gym.make("dmc/hopper-gravity-native-v0")   # the installed MuJoCo's own physics

Each id builds exactly ``dmc.domains.make_env(domain)`` (1000-step time limit). This module imports
only gymnasium, so ``import dmc`` stays light: the domain names are listed here (a test checks them
against ``dmc.domains.DOMAINS``) and the simulator is built on ``gym.make``."""

from __future__ import annotations

NAMESPACE = "dmc"
VERSION = "v0"
DOMAIN_NAMES = tuple(f"{r}-{s}" for r in ("hopper", "walker2d", "halfcheetah", "ant")
                     for s in ("source", "gravity", "kinematic"))


def gym_id(domain: str) -> str:
    """``hopper-gravity`` -> ``dmc/hopper-gravity-v0``; ``hopper-gravity@native`` -> ``dmc/hopper-gravity-native-v0``."""
    key, _, physics = domain.partition("@")
    return f"{NAMESPACE}/{key}{'-' + physics if physics else ''}-{VERSION}"


def make(domain: str, **kwargs):
    """The entry point: the unwrapped env of ``make_env`` (``gym.make`` adds its own wrappers)."""
    from dmc.domains.env import make_env

    return make_env(domain, **kwargs).unwrapped


def register_all() -> list[str]:
    """Register every domain in both physics (ids already registered are left alone); returns the ids."""
    import gymnasium as gym

    ids = []
    for key in DOMAIN_NAMES:
        for domain in (key, f"{key}@native"):
            name = gym_id(domain)
            if name not in gym.registry:
                gym.register(id=name, entry_point=f"{__name__}:make", kwargs={"domain": domain},
                             max_episode_steps=1000)
            ids.append(name)
    return ids
