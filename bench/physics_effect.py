"""The effect of the simulator physics on a policy's return: the bundled behaviour policies evaluated
in the default mujoco210 physics and in ``<domain>@native`` (docs/domains-and-data.md, "Fidelity").

    .venv/bin/python bench/physics_effect.py [--episodes 10]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from dmc.behavior.policies import load_policy
from dmc.evaluate import evaluate_policy

POLICIES = [("hopper-source", "expert"), ("hopper-source", "medium"), ("walker2d-source", "expert"),
            ("walker2d-source", "medium"), ("walker2d-kinematic", "expert"), ("hopper-gravity", "expert")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    for domain, which in POLICIES:
        policy = load_policy(domain, which)
        row = {"policy": f"{domain} {which}"}
        for physics, name in (("mujoco210", domain), ("native", f"{domain}@native")):
            ev = evaluate_policy(name, lambda o: policy(o, rng, deterministic=True), args.episodes)
            row[physics] = {k: round(ev[k], 1) for k in ("return_mean", "return_std", "normalized")}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
