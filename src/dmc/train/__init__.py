"""The scan-fused offline training loop with checkpoint/resume and periodic evaluation."""

from dmc.train.loop import TrainConfig, TrainResult, train_offline, train_offline_seeds

__all__ = ["TrainConfig", "TrainResult", "train_offline", "train_offline_seeds"]
