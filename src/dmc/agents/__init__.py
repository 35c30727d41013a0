"""Offline learners: IQL, the target-behaviour CVAE prior, and the source-sample treatments."""

from dmc.agents.cvae import CVAE, CVAEConfig, elbo, train_cvae
from dmc.agents.iql import IQLConfig, expectile_loss, init_iql, make_update, policy_action, td_loss
from dmc.agents.treatments import Treatment

__all__ = [
    "CVAE", "CVAEConfig", "IQLConfig", "Treatment", "elbo", "expectile_loss", "init_iql", "make_update",
    "policy_action", "td_loss", "train_cvae",
]
