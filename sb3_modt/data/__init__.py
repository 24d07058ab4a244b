"""Trajectory datasets: in-memory container, window sampler, loaders, scores and collection."""

from sb3_modt.data.dataset import Episode, TrajectoryDataset, WindowBatch, WindowSampler
from sb3_modt.data.scores import normalized_score

__all__ = ["Episode", "TrajectoryDataset", "WindowBatch", "WindowSampler", "normalized_score"]
