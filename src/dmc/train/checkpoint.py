"""The training loop's checkpoint: the whole learner state, the curves and each seed's best actor,
in one ``dmc.checkpoint`` file written after every chunk, with the constant behaviour prior kept once
in a file beside it. ``save`` and ``load`` are all the loop calls."""

from __future__ import annotations

import json
from pathlib import Path

import jax
from flax import serialization

from dmc import checkpoint
from dmc.errors import DmcError

TRAIN_FORMAT = "dmc-train-checkpoint/1"
PRIOR_FORMAT = "dmc-train-prior/1"
PRIOR_FILE = "prior.msgpack"  # beside the checkpoint: the behaviour prior the run trains with


def _split_prior(path: Path, state_dict: dict) -> dict:
    """The state dict with the behaviour prior replaced by a reference to ``PRIOR_FILE``.

    The prior is a constant of the run (the target-behaviour CVAE, Eq. 11), yet it is as large as the
    rest of a DmC state: written into every checkpoint it doubled the file (walker2d: 8.7 MiB, over what a
    committed run folder should hold) and every commit of a run in run-cache/. It is written once, and
    again only if it changed; the checkpoint keeps its sha256, so a resume uses exactly that prior."""
    prior = state_dict.get("prior")
    if not prior:  # None (no prior) or an empty subtree: nothing worth a file
        return state_dict
    digest = checkpoint.tree_sha256(prior)
    ppath = path.with_name(PRIOR_FILE)
    try:
        same = checkpoint.tree_sha256(checkpoint.read(ppath, PRIOR_FORMAT, "behaviour prior")) == digest
    except DmcError:  # none yet, or a damaged one: (re)write it
        same = False
    if not same:
        checkpoint.write(ppath, prior, PRIOR_FORMAT)
    return {**state_dict, "prior": {"file": PRIOR_FILE, "sha256": digest}}


def _join_prior(path: Path, state_dict: dict, template) -> dict:
    """The inverse of ``_split_prior``. The prior is the run's own prior stage (``template``'s) where its
    sha256 is the one the checkpoint recorded, else the one in the prior file (a resume elsewhere,
    where the stage was made again and differs in bytes: the run goes on with the prior it started
    with)."""
    ref = state_dict.get("prior")
    if not ref:  # no behaviour prior
        return state_dict
    own = serialization.to_state_dict(jax.device_get(getattr(template, "prior", None)))
    if own and checkpoint.tree_sha256(own) == ref["sha256"]:
        return {**state_dict, "prior": own}
    ppath = path.with_name(str(ref["file"]))
    prior = checkpoint.read(ppath, PRIOR_FORMAT, f"behaviour prior of {path.name}")
    if checkpoint.tree_sha256(prior) != ref["sha256"]:
        raise DmcError(f"{ppath}: not the behaviour prior {path} was trained with "
                       f"(sha256 {checkpoint.tree_sha256(prior)[:12]}…, the checkpoint expects {str(ref['sha256'])[:12]}…)")
    return {**state_dict, "prior": prior}


def save(path: Path, state, curves: list[list[dict]], vmapped: bool, best: list[dict | None] | None = None) -> None:
    """The checkpoint carries the sha256 of its own payload, so a file changed in place is caught.

    ``best[i]`` (``{"step", "normalized", "actor"}`` or None) is seed i's best-evaluated actor, kept
    so that a resumed run still exports the actor of its best evaluation. The constant behaviour
    prior goes to its own file (``_split_prior``) before the checkpoint is written."""
    best_blob = {str(i): {"step": int(b["step"]), "normalized": float(b["normalized"]),
                          "actor": serialization.to_state_dict(b["actor"])}
                 for i, b in enumerate(best or []) if b is not None}
    state_dict = _split_prior(path, serialization.to_state_dict(jax.device_get(state)))
    checkpoint.write(path, {"state": state_dict, "curve": json.dumps(curves if vmapped else curves[0]),
                            "best": best_blob}, TRAIN_FORMAT)


def load(path: Path, template, vmapped: bool):
    """(state, curves, best) from a checkpoint ``save`` wrote; a DmcError if it is damaged or of another
    layout, or its prior file is missing or not its prior. ``best`` is one entry per seed (see ``save``)."""
    blob = checkpoint.read(path, TRAIN_FORMAT, "training checkpoint")
    try:
        curves = json.loads(blob["curve"])
        state_dict = _join_prior(path, blob["state"], template)
        state = serialization.from_state_dict(template, state_dict)
        n = len(curves) if vmapped else 1
        actor_template = jax.tree.map(lambda x: x[0], state.actor.params) if vmapped else state.actor.params
        best: list[dict | None] = [None] * n
        for key, b in blob["best"].items():
            best[int(key)] = {"step": int(b["step"]), "normalized": float(b["normalized"]),
                              "actor": serialization.from_state_dict(actor_template, b["actor"])}
    except DmcError:
        raise
    except Exception as e:  # msgpack, JSON and tree-structure errors of a truncated or foreign file
        raise DmcError(f"{path}: unreadable checkpoint ({type(e).__name__}: {e})") from None
    return state, (curves if vmapped else [curves]), best
