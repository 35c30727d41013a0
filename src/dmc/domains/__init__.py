"""Robots x shifts: Gymnasium MuJoCo v5 environments with gravity and kinematic edits."""

from dmc.domains.env import domain_xml, make_env, make_vector_env
from dmc.domains.registry import (
    DOMAINS, ROBOTS, SHIFTS, Domain, get_domain, list_domains, normalized_score,
)
from dmc.domains.sim import Simulator

__all__ = [
    "DOMAINS", "ROBOTS", "SHIFTS", "Domain", "Simulator", "domain_xml", "get_domain",
    "list_domains", "make_env", "make_vector_env", "normalized_score",
]
