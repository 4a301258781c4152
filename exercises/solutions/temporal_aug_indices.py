"""Solution: temporal-augmentation index selection (see ``exercises/temporal_aug_indices.py``)."""

import numpy as np


def temporal_aug_indices(mode, segment_start, segment_len, alpha: float) -> np.ndarray:
    """Sorted int indices (K,) of the steps kept by temporal augmentation."""
    mode = np.asarray(mode)  # (T,)
    segment_start = np.asarray(segment_start)  # (T,)
    segment_len = np.asarray(segment_len)  # (T,)
    t = np.arange(len(mode))  # (T,)
    rel = t - segment_start  # (T,) steps since the waypoint was given
    keep = (mode == 0) & (rel <= alpha * segment_len)  # (T,)
    return np.nonzero(keep)[0]
