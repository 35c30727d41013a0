"""Algorithms as (gap estimator, diffusion or not, source-sample treatment, policy prior).

Every algorithm runs the same pipeline and the same learner; only these fields differ.
"""

from __future__ import annotations

from dataclasses import dataclass

from dmc.agents.treatments import Treatment
from dmc.errors import DmcError


@dataclass(frozen=True)
class Algo:
    name: str
    estimator: str | None  # "knn" | "knn-conditional" | None (no scores: every source sample has w = 1)
    diffusion: bool  # upsample the source with guided diffusion (stage 2)
    treatment: Treatment
    cvae_lambda: float  # lambda of Eq. 11; 0 disables the target-behaviour prior
    guidance: float | None = None  # None: the diffusion profile's default (1.2); 0: unconditional
    description: str = ""


ALGOS = {
    "dmc": Algo("dmc", "knn", True, Treatment("dmc", xi=0.5), 0.1,
                description="DmC: k-NN scores, guided diffusion, weighted+filtered source TD, CVAE prior"),
    "iql": Algo("iql", None, False, Treatment("uniform"), 0.0,
                description="IQL on source ∪ target (the paper's IQL row)"),
    "dmc-k": Algo("dmc-k", "knn", False, Treatment("dmc", xi=0.5), 0.1,
                  description="DmC with the k-NN score only, no diffusion"),
}


def get_algo(name: str) -> Algo:
    try:
        return ALGOS[name]
    except KeyError:
        raise DmcError(f"unknown algorithm {name!r}; expected one of {', '.join(ALGOS)}") from None
