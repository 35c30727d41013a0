"""The scan-fused offline training loop with checkpoint/resume and periodic evaluation."""

from dmc.train.loop import TrainConfig, train_offline, train_offline_seeds

__all__ = ["TrainConfig", "train_offline", "train_offline_seeds"]
