"""Offline learners: IQL, BOSA, SRPO, the target-behaviour CVAE prior, and the source-sample treatments."""

from dmc.agents.bosa import BOSAConfig, init_bosa, make_bosa_update
from dmc.agents.cvae import CVAE, CVAEConfig, elbo, train_cvae
from dmc.agents.iql import IQLConfig, expectile_loss, init_iql, make_update, policy_action, td_loss
from dmc.agents.learners import LEARNERS, make_learner
from dmc.agents.state import BOSAState, IQLState, LearnerState, SRPOState
from dmc.agents.srpo import SRPOConfig, init_srpo, make_srpo_update
from dmc.agents.treatments import Treatment

__all__ = [
    "BOSAConfig", "BOSAState", "CVAE", "CVAEConfig", "IQLConfig", "IQLState", "LEARNERS", "LearnerState", "SRPOConfig", "SRPOState", "Treatment", "elbo",
    "expectile_loss", "init_bosa", "init_iql", "init_srpo", "make_bosa_update", "make_learner", "make_srpo_update",
    "make_update", "policy_action", "td_loss", "train_cvae",
]
