"""Training: ``train(TrainConfig) -> run folder`` (loop.py), run checkpoints, DDP helpers."""

from trajpool.train.config import TrainConfig, load_train_config
from trajpool.train.loop import train

__all__ = ["TrainConfig", "load_train_config", "train"]
