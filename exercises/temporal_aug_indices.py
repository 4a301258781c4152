"""Exercise: temporal-augmentation index selection (notebook 06).

Goal
    Understand temporal augmentation (TA): the interpolated steps right after a waypoint was
    given see a slightly different observation but share the *same* waypoint label, so they are
    extra training samples. The paper keeps the steps

        { t : t' <= t <= t' + alpha * k_t' }

    of every waypoint segment, where t' is the step the waypoint was given and k_t' the number of
    controller steps the segment took. alpha = 0 keeps only t'; alpha = 1 the whole segment; the
    paper uses alpha = 0.2 (Square: 300 waypoint samples become about 1800).

What to implement
    ``temporal_aug_indices(mode, segment_start, segment_len, alpha) -> indices``

    * ``mode`` (T,) 0 waypoint / 1 dense / 2 terminate; ``segment_start`` (T,) t' of each step's
      segment; ``segment_len`` (T,) k_t' of it (the dataset fields of the same names).
    * Keep step t when ``mode[t] == 0`` and ``t - segment_start[t] <= alpha * segment_len[t]``.
    * Return the kept step indices as a sorted 1-D integer array (not a boolean mask).

Evaluation criterion
    ``python -m sphinx_lab.exercises check temporal_aug_indices`` passes: the same index set as
    ``sphinx_lab.data.waypoint_dataset.temporal_aug_indices`` on random episode layouts and on
    the edge cases (alpha 0 and 1, a step exactly on the bound, one-step segments, dense-only).
    An off-by-one (``<`` instead of ``<=``) fails it.

Expected time: 15 minutes.
"""

import numpy as np


def temporal_aug_indices(mode, segment_start, segment_len, alpha: float) -> np.ndarray:
    """Sorted int indices (K,) of the steps kept by temporal augmentation."""
    mode = np.asarray(mode)  # (T,)
    segment_start = np.asarray(segment_start)  # (T,)
    segment_len = np.asarray(segment_len)  # (T,)
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # 1. t = 0..T-1 and the position t - t' of each step inside its segment
    # 2. keep waypoint steps inside the first alpha * k of their segment (inclusive bound)
    # 3. return the indices of the kept steps
    raise NotImplementedError("YOUR CODE HERE: implement the temporal-augmentation selection")
    # -----------------------------------------------------------------------------------------
