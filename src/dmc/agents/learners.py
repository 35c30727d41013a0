"""The learners by name: ``make_learner(name, ...) -> (initial state, update)`` for the shared loop.

  iql   IQL with per-sample source TD weights and the optional target-behaviour prior (Eqs. 10-11):
        DmC, its ablations, IQL, DARA, IGDF, OTDF
  srpo  IQL plus SRPO's discriminator-shaped source rewards (``dmc.agents.srpo``)
  bosa  BOSA's supported value and policy optimisation (``dmc.agents.bosa``)

Every update is ``update(state, src, tar) -> (state, metrics)`` and every state is a
``dmc.agents.state.LearnerState`` (key, step, actor), which is all ``dmc.train.train_offline`` and
the evaluation need.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax

from dmc.agents.bosa import BOSAConfig, init_bosa, make_bosa_update
from dmc.agents.iql import IQLConfig, init_iql, make_update
from dmc.agents.srpo import SRPOConfig, init_srpo, make_srpo_update
from dmc.agents.state import LearnerState
from dmc.errors import DmcError

LEARNERS = ("iql", "srpo", "bosa")
SRPO_PREFIX = "srpo_"  # ``learner.srpo_coef=0.3``: SRPOConfig's fields, beside the IQL fields SRPO also has


def srpo_config(hidden: tuple[int, ...], knobs: dict | None = None) -> SRPOConfig:
    """SRPO's discriminator config: the profile's widths, then the ``learner.srpo_*`` knobs."""
    own = {k[len(SRPO_PREFIX):]: v for k, v in (knobs or {}).items() if k.startswith(SRPO_PREFIX)}
    return SRPOConfig(**{"hidden": hidden, **own})


def learner_config(name: str, hidden: tuple[int, ...] = (256, 256), steps: int = 1_000_000, cvae_lambda: float = 0.1,
                   iql: dict | None = None, knobs: dict | None = None) -> "IQLConfig | BOSAConfig":
    """The resolved config of learner ``name`` (what ``make_learner`` builds it from; the record stores
    it whole). ``knobs`` (``--set learner.FIELD``) that the learner's config lacks are an error."""
    knobs = dict(knobs or {})
    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}; expected one of {', '.join(LEARNERS)}")
    config = BOSAConfig if name == "bosa" else IQLConfig
    if name == "srpo":  # its discriminator's knobs are srpo_-prefixed; the rest are IQL's
        srpo_fields = {SRPO_PREFIX + f.name for f in dataclasses.fields(SRPOConfig)}
        knobs = {k: v for k, v in knobs.items() if k not in srpo_fields}
    missing = sorted(set(knobs) - {f.name for f in dataclasses.fields(config)})
    if missing:
        raise DmcError(f"--set learner.{missing[0]}: the {name} learner ({config.__name__}) has no field "
                       f"{missing[0]!r}; its fields: {', '.join(f.name for f in dataclasses.fields(config))}")
    if name == "bosa":  # of the IQL fields BOSA's own actor takes only the form of its log-std
        shared = {k: v for k, v in (iql or {}).items() if k == "actor_log_std"}
        return BOSAConfig(hidden=hidden, policy_lambda=cvae_lambda, **shared, **knobs)
    return IQLConfig(hidden=hidden, steps=steps, cvae_lambda=cvae_lambda, **(iql or {}), **knobs)


def make_learner(name: str, key, obs_dim: int, action_dim: int, hidden: tuple[int, ...] = (256, 256),
                 steps: int = 1_000_000, cvae_lambda: float = 0.1, cvae_model=None, cvae_params=None,
                 iql: dict | None = None, knobs: dict | None = None) -> tuple[LearnerState, Callable]:
    """The initial state and the pure update of learner ``name``.

    ``cvae_lambda`` is Eq. 11's lambda for IQL/SRPO and lambda_pi for BOSA; ``steps`` sets IQL's
    actor schedule; ``iql`` sets other ``IQLConfig`` fields (actor_loss, prior, td_norm, ...) of the
    IQL-based learners (BOSA has its own actor and ignores them). ``knobs`` are the user's
    ``--set learner.FIELD`` values for this learner's config: a field it does not have is an error
    (e.g. ``expectile`` for BOSA), never silently ignored.
    """
    cfg = learner_config(name, hidden, steps, cvae_lambda, iql, knobs)
    if name in ("iql", "srpo"):
        k_iql, k_disc = jax.random.split(key)
        state = init_iql(key if name == "iql" else k_iql, obs_dim, action_dim, cfg, prior=cvae_params)
        update = make_update(cfg, cvae_model)
        if name == "srpo":
            scfg = srpo_config(hidden, knobs)
            state, update = init_srpo(k_disc, obs_dim, state, scfg), make_srpo_update(update, scfg)
        return state, update
    if name == "bosa":
        return init_bosa(key, obs_dim, action_dim, cfg, prior=cvae_params), make_bosa_update(cfg, cvae_model)
    raise ValueError(f"unknown learner {name!r}; expected one of {', '.join(LEARNERS)}")
