"""MO-TRDT's action regions: a uniform grid of ``n_bins`` per action dimension, ordinally encoded.

Paper §4.2: each dimension of an action scaled to ``[-1, 1]`` falls into one of ``b`` equal-width bins;
bin ``k`` is written as the ordinal vector whose first ``k + 1`` entries are 1 (Cheng et al., 2008), and
the ``d`` vectors are concatenated into ``b * d`` bits (not a one-hot over ``b ** d`` regions).
"""

from __future__ import annotations

import numpy as np


def region_bins(scaled_actions: np.ndarray, n_bins: int) -> np.ndarray:
    """Bin index in ``[0, n_bins)`` of each action dimension; ``-1`` goes to bin 0 and ``+1`` to the last."""
    if n_bins < 1:
        raise ValueError(f"n_bins: must be >= 1, got {n_bins}")
    scaled = np.asarray(scaled_actions, dtype=np.float64)
    return np.clip(np.floor((scaled + 1.0) * 0.5 * n_bins), 0, n_bins - 1).astype(np.int64)


def ordinal_regions(scaled_actions: np.ndarray, n_bins: int) -> np.ndarray:
    """Ordinal codes ``(..., n_bins * act_dim)`` as float32 of actions scaled to ``[-1, 1]``."""
    bins = region_bins(scaled_actions, n_bins)  # (..., d)
    codes = np.arange(n_bins) <= bins[..., None]  # (..., d, b): first k + 1 entries set
    return codes.reshape(*bins.shape[:-1], -1).astype(np.float32)


def decode_regions(codes: np.ndarray, n_bins: int) -> np.ndarray:
    """Bin index per dimension from (possibly predicted) ordinal codes or probabilities.

    Entries above 0.5 count as 1 (the paper's threshold); the bin is the number of set entries minus one,
    so a code that is not a clean ordinal prefix still decodes to the nearest reading.
    """
    codes = np.asarray(codes)
    bits = codes.reshape(*codes.shape[:-1], -1, n_bins) > 0.5
    return np.clip(bits.sum(axis=-1) - 1, 0, n_bins - 1).astype(np.int64)
