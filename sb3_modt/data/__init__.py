"""Trajectory datasets: in-memory container, window sampler, loaders, scores and collection."""

from sb3_modt.data.dataset import Episode, TrajectoryDataset, WindowBatch, WindowSampler
from sb3_modt.data.loading import check_spaces, load_dataset
from sb3_modt.data.registry import list_datasets
from sb3_modt.data.scores import normalized_score
from sb3_modt.data.sources import DatasetError

__all__ = [
    "DatasetError",
    "Episode",
    "TrajectoryDataset",
    "WindowBatch",
    "WindowSampler",
    "check_spaces",
    "list_datasets",
    "load_dataset",
    "normalized_score",
]
