"""Experiment tracking: TensorBoard event files for every run, W&B when asked for.

Each evaluation row of the training loop (step, normalized score, returns, mean losses) becomes a
scalar per key; the training losses come every ``log_every`` learner steps instead (``log_losses``,
the means the scan-fused loop returns per segment of its chunk), so a curve has more than one point
per evaluation. TensorBoard files go to ``<run>/tb/`` (``tensorboard --logdir runs/``, ``pip install
'dmc[tensorboard]'`` for the viewer). W&B is
optional (``pip install 'dmc[wandb]'``) and offline unless ``WANDB_MODE`` or ``WANDB_API_KEY``
says otherwise, so ``--wandb`` never needs a network; ``wandb sync`` uploads an offline run later.
"""

from __future__ import annotations

import os
from pathlib import Path

from dmc.errors import DmcError
from dmc.paths import naming


class Tracker:
    def __init__(self, folder: "str | Path", name: str, config: dict, wandb: bool = False):
        from tensorboardX import SummaryWriter

        self.folder = Path(folder)
        self.tb = SummaryWriter(logdir=str(self.folder / "tb"), flush_secs=10)
        self.tb.add_text("config", f"```\n{config}\n```", 0)
        self.wandb = None
        self.per_segment: set[str] = set()  # the keys log_losses reports; the evaluation rows leave them out
        if wandb:
            try:
                import wandb as wb
            except ImportError:
                raise DmcError("--wandb needs the wandb package: pip install 'dmc[wandb]'") from None
            mode = os.environ.get("WANDB_MODE") or ("online" if os.environ.get("WANDB_API_KEY") else "offline")
            self.wandb = wb.init(project=os.environ.get("WANDB_PROJECT", "dmc"), name=name, config=config,
                                 dir=str(self.folder), mode=mode, resume="allow", id=_wandb_id(name))

    def log_losses(self, points: "list[tuple[int, dict]]") -> None:
        """Training metrics ``[(step, {key: mean over the steps since the previous point})]``."""
        for step, values in points:
            scalars = {k: float(v) for k, v in values.items()}
            self.per_segment.update(scalars)
            with naming(self.folder / "tb"):  # the event writer's errors name no file
                for key, value in scalars.items():
                    self.tb.add_scalar(f"train/{key}", value, int(step))
            if self.wandb is not None:
                self.wandb.log(scalars, step=int(step))

    def log(self, row: dict) -> None:
        step = int(row["step"])
        scalars = {k: float(v) for k, v in row.items()
                   if k != "step" and k not in self.per_segment and isinstance(v, (int, float))}
        with naming(self.folder / "tb"):  # the event writer's errors name no file
            for key, value in scalars.items():
                self.tb.add_scalar(f"eval/{key}" if _is_eval(key) else f"train/{key}", value, step)
            self.tb.flush()
        if self.wandb is not None:
            self.wandb.log(scalars, step=step)

    def close(self) -> None:
        self.tb.close()
        if self.wandb is not None:
            self.wandb.finish()


def _wandb_id(name: str) -> str:
    """A stable run id from the run's name, so a resumed run continues its W&B run."""
    import hashlib

    return hashlib.sha1(name.encode()).hexdigest()[:16]


def _is_eval(key: str) -> bool:
    """Evaluation scalars (returns, episode lengths and falls in either simulator, action distances to
    the data) vs the chunk's training means."""
    return key.removeprefix("source_") in ("normalized", "normalized_std", "return_mean", "return_std",
                                           "length_mean", "falls") \
        or key.endswith("_action_mse")
