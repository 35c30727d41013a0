"""Behaviour policies and D4RL-style dataset generation."""

from dmc.behavior.rollout import random_policy, rollout

__all__ = ["random_policy", "rollout"]
