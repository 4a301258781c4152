"""Exercise: the soft salient target (notebook 04).

Goal
    Turn the demonstrator's single 3-D click into a *soft* label map over the point cloud, the
    target of the salient-point head (paper eq. 1). A soft map tolerates clicks that are a few
    millimetres off and tells the policy that a whole neighbourhood (a handle, a rim) is salient.

What to implement
    ``soft_salient_target(xyz, click, radius) -> p``

    * ``xyz`` (B, N, 3) torch points, ``click`` (B, 3) the click of each cloud, ``radius`` = r.
    * ``d_i = |xyz_i - click|``; weight ``w_i = max(r - d_i, 0)``: largest at the click, 0 at and
      beyond r. (Careful: eq. 1 in the paper reads ``p_i ∝ d``, but its text and the authors'
      code make the probability *decrease* with distance, which is what ``r - d`` does.)
    * Normalise per cloud so that each row sums to 1 (the authors also divide by the maximum
      first; that does not change the normalised result).
    * If a cloud has no point within r, give its nearest point probability 1 (a one-hot). Decide
      this per cloud (row): in one batch some clouds may have points within r and others none.

Evaluation criterion
    ``python -m sphinx_lab.exercises check soft_salient_target`` passes: your map matches the
    library's labels (``sphinx_lab.data.waypoint_dataset.soft_salient_target_np``, the targets the
    policy is trained on) to 1e-5 on random clouds and on the edge
    cases (click on a point, a single point in range, points at the radius, several clouds in a
    batch, no point in range, a batch mixing clouds with and without points in range). A hard
    one-hot target fails it.

Expected time: 20 minutes.
"""

import torch


def soft_salient_target(xyz: torch.Tensor, click: torch.Tensor, radius: float = 0.05) -> torch.Tensor:
    """Soft salient map (B, N) from points ``xyz`` (B, N, 3) and clicks ``click`` (B, 3)."""
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # 1. distances d (B, N) from every point to its cloud's click
    # 2. weights max(radius - d, 0)
    # 3. rows with no weight (decided per row): one-hot on the nearest point
    # 4. normalise each row to sum 1
    raise NotImplementedError("YOUR CODE HERE: implement the soft salient target")
    # -----------------------------------------------------------------------------------------
