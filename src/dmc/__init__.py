"""dmc: cross-domain offline RL with limited target data (DmC and its baselines)."""

__version__ = "0.1.0"

__all__ = ["__version__", "load_policy"]


def _register_gym_ids() -> None:
    """``gym.make("dmc/hopper-gravity-v0")`` after ``import dmc`` (``dmc.gym_ids``)."""
    try:
        from dmc.gym_ids import register_all
    except ImportError:  # gymnasium missing: the rest of dmc says so where it needs it
        return
    register_all()


_register_gym_ids()


def __getattr__(name: str):
    # ``dmc.load_policy`` is imported on first use, so ``import dmc`` (and ``dmc --version``) stays light
    if name == "load_policy":
        from dmc.policy import load_policy

        return load_policy
    raise AttributeError(f"module 'dmc' has no attribute {name!r}")
