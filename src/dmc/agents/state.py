"""The learners' states as typed pytrees (``flax.struct.PyTreeNode``), one class per learner.

What the training loop and the evaluation read of every learner (its PRNG key, step and actor) is
the base class, so the loop needs no knowledge of a learner's other parts. A field that is None
(no behaviour prior, no discriminator) is an empty subtree: states of several seeds still stack
and vmap as one. ``serialization.to_state_dict`` gives the same field-name dict the learners'
string-keyed states had, so training checkpoints keep their layout.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.struct
from flax.training.train_state import TrainState


class LearnerState(flax.struct.PyTreeNode):
    """What every learner has: the PRNG key, the update count and the actor (tanh(mu(s)) acts)."""
    key: Any
    step: Any
    actor: TrainState


class IQLState(LearnerState):
    """IQL's twin Q, its Polyak target and V; ``prior`` is the target-behaviour CVAE's parameters
    (Eq. 11), a constant carried in the state so each seed can have its own."""
    q: TrainState
    q_target: Any
    v: TrainState
    prior: Any = None


class SRPOState(IQLState):
    """IQL's state plus SRPO's state discriminator D(s)."""
    disc: Any = None


class BOSAState(LearnerState):
    """BOSA's (TD3/SPOT-style) twin Q and actor with their Polyak targets, and the behaviour CVAE."""
    q: TrainState
    q_target: Any
    actor_target: Any
    prior: Any = None


def fields_of(state: LearnerState) -> dict:
    """The state's fields by name (to build a subclass's state from it)."""
    return {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
