"""The learners by name: a row of ``LEARNERS`` each, which the shared loop needs nothing else of.

  iql   IQL with per-sample source TD weights and the optional target-behaviour prior (Eqs. 10-11):
        DmC, its ablations, IQL, DARA, IGDF, OTDF
  srpo  IQL plus SRPO's discriminator-shaped source rewards (``dmc.agents.srpo``)
  bosa  BOSA's supported value and policy optimisation (``dmc.agents.bosa``)

A row is the learner's config class and how its initial state and pure update are made from that
config; a new learner is its module plus one row. Every update is ``update(state, src, tar) ->
(state, metrics)`` and every state is a ``dmc.agents.state.LearnerState`` (key, step, actor), which
is all ``dmc.train.train_offline`` and the evaluation need.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import jax

from dmc.agents.bosa import BOSAConfig, init_bosa, make_bosa_update
from dmc.agents.iql import IQLConfig, init_iql, make_update
from dmc.agents.srpo import SRPOConfig, init_srpo, make_srpo_update
from dmc.agents.state import LearnerState
from dmc.errors import DmcError


@dataclass(frozen=True)
class Addon:
    """A part a learner adds on top of another one's state and update (SRPO's discriminator on IQL),
    with its own config: ``--set learner.<name>_<field>`` reaches it."""

    name: str
    config: type
    init: Callable  # (key, obs_dim, state, cfg) -> state
    wrap: Callable  # (update, cfg) -> update

    @property
    def prefix(self) -> str:
        return self.name + "_"


@dataclass(frozen=True)
class Learner:
    """A learner: its config class, ``init(key, obs_dim, action_dim, cfg, prior) -> state`` and
    ``update(cfg, cvae_model) -> update``, and an optional ``addon``."""

    config: type
    init: Callable
    update: Callable
    addon: Addon | None = None


LEARNERS: dict[str, Learner] = {
    "iql": Learner(IQLConfig, init_iql, make_update),
    "srpo": Learner(IQLConfig, init_iql, make_update, Addon("srpo", SRPOConfig, init_srpo, make_srpo_update)),
    "bosa": Learner(BOSAConfig, init_bosa, make_bosa_update),
}


def _names(config: type) -> list[str]:
    return [f.name for f in dataclasses.fields(config)]


@dataclass(frozen=True)
class ResolvedLearner:
    """Learner ``name`` with its configs resolved: what ``build`` makes its state and update from,
    and what the record stores whole (``record``)."""

    name: str
    config: object
    addon_config: object | None = None

    def build(self, key, obs_dim: int, action_dim: int, cvae_model=None, cvae_params=None
              ) -> tuple[LearnerState, Callable]:
        """The initial state and the pure update."""
        row = LEARNERS[self.name]
        if row.addon is None:
            return row.init(key, obs_dim, action_dim, self.config, prior=cvae_params), row.update(self.config, cvae_model)
        k_base, k_addon = jax.random.split(key)
        state = row.init(k_base, obs_dim, action_dim, self.config, prior=cvae_params)
        update = row.update(self.config, cvae_model)
        return (row.addon.init(k_addon, obs_dim, state, self.addon_config),
                row.addon.wrap(update, self.addon_config))

    def record(self) -> dict:
        """The config as the result record keeps it: its class, every field, the addon's under its name."""
        out = {"class": type(self.config).__name__, **dataclasses.asdict(self.config)}
        if self.addon_config is not None:
            out[LEARNERS[self.name].addon.name] = dataclasses.asdict(self.addon_config)
        return out


def resolve_learner(name: str, settings: dict, knobs: dict | None = None) -> ResolvedLearner:
    """Learner ``name``'s configs from ``settings`` (what the run's profile sets: each config takes the
    entries it has a field for) and ``knobs`` (``--set learner.FIELD``), which must all be fields of
    its config or of its addon's (``<addon>_FIELD``): one it lacks is an error, never silently ignored."""
    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}; expected one of {', '.join(LEARNERS)}")
    row = LEARNERS[name]
    knobs, own = dict(knobs or {}), {}
    if row.addon is not None:
        prefixed = {row.addon.prefix + f: f for f in _names(row.addon.config)}
        own = {prefixed[k]: knobs.pop(k) for k in list(knobs) if k in prefixed}
    fields = _names(row.config)
    missing = sorted(set(knobs) - set(fields))
    if missing:
        raise DmcError(f"--set learner.{missing[0]}: the {name} learner ({row.config.__name__}) has no field "
                       f"{missing[0]!r}; its fields: {', '.join(fields)}")

    def make(config: type, values: dict):
        return config(**{k: v for k, v in settings.items() if k in _names(config)}, **values)

    return ResolvedLearner(name, make(row.config, knobs), None if row.addon is None else make(row.addon.config, own))


def learner_settings(hidden: tuple[int, ...], steps: int, cvae_lambda: float, iql: dict | None = None) -> dict:
    """The settings a run gives every learner: widths, IQL's actor schedule, Eq. 11's lambda (IQL's
    ``cvae_lambda``, BOSA's ``policy_lambda``) and the IQL choices of ``iql``."""
    return {"hidden": hidden, "steps": steps, "cvae_lambda": cvae_lambda, "policy_lambda": cvae_lambda, **(iql or {})}


def learner_config(name: str, hidden: tuple[int, ...] = (256, 256), steps: int = 1_000_000, cvae_lambda: float = 0.1,
                   iql: dict | None = None, knobs: dict | None = None) -> ResolvedLearner:
    """The resolved configs of learner ``name`` (``make_learner``'s arguments)."""
    return resolve_learner(name, learner_settings(hidden, steps, cvae_lambda, iql), knobs)


def make_learner(name: str, key, obs_dim: int, action_dim: int, hidden: tuple[int, ...] = (256, 256),
                 steps: int = 1_000_000, cvae_lambda: float = 0.1, cvae_model=None, cvae_params=None,
                 iql: dict | None = None, knobs: dict | None = None) -> tuple[LearnerState, Callable]:
    """The initial state and the pure update of learner ``name``.

    ``cvae_lambda`` is Eq. 11's lambda for IQL/SRPO and lambda_pi for BOSA; ``steps`` sets IQL's
    actor schedule; ``iql`` sets other ``IQLConfig`` fields (actor_loss, prior, td_norm, ...) of the
    IQL-based learners (BOSA's own actor takes only ``actor_log_std``). ``knobs`` are the user's
    ``--set learner.FIELD`` values for this learner's config (see ``resolve_learner``).
    """
    return learner_config(name, hidden, steps, cvae_lambda, iql, knobs).build(key, obs_dim, action_dim,
                                                                             cvae_model, cvae_params)
