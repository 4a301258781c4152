"""Exercise: the top-k waypoint read-out (notebook 05).

Goal
    See how the per-point predictions become one waypoint position at inference. The policy
    scores every point (a salient logit) and predicts its offset; the waypoint is the average of
    ``point - offset`` over the k most salient points (the authors use k = 3 per pass, 3 passes
    with different FPS samples, i.e. 9 points).

What to implement
    ``topk_readout(xyz, logits, offsets, k) -> (3,)``

    * ``xyz`` (N, 3), ``logits`` (N,), ``offsets`` (N, 3): torch tensors of ONE cloud.
    * Pick the k points with the highest logits (``torch.topk``); if k > N use all N points.
    * Return the mean of ``xyz - offsets`` over them.

Evaluation criterion
    ``python -m sphinx_lab.exercises check topk_readout`` passes: your position matches
    ``sphinx_lab.policies.waypoint.topk_readout`` to 1e-6 on random clouds and on the edge cases
    (k = 1, k = N, k > N, negative logits).

Expected time: 10 minutes.
"""

import torch


def topk_readout(xyz: torch.Tensor, logits: torch.Tensor, offsets: torch.Tensor, k: int = 3) -> torch.Tensor:
    """Waypoint position (3,) from one cloud's points (N, 3), salient logits (N,) and offsets (N, 3)."""
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # 1. indices of the k largest logits (k clipped to N)
    # 2. candidate waypoints xyz - offsets at those indices, (k, 3)
    # 3. their mean
    raise NotImplementedError("YOUR CODE HERE: implement the top-k read-out")
    # -----------------------------------------------------------------------------------------
