"""dmc: cross-domain offline RL with limited target data (DmC and its baselines)."""

__version__ = "0.1.0"
