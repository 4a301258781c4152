"""Exercise: the masked offset loss (notebook 05).

Goal
    Learn how SPHINX predicts the waypoint *relative to* salient points. Every point predicts an
    offset; only the offsets of salient points are trained (paper eq. 3)::

        L_offset = 1 / #{i : p_i > 0} * sum_{i : p_i > 0} || offset_target_i - offset_pred_i ||^2

    Sign convention of this kit (and of the authors' code): the offset target of point i is
    ``xyz_i - waypoint_pos`` (point minus waypoint), so the waypoint is read out as
    ``point - offset``. (The paper writes ``xi - phi_i - phî_i``, i.e. the opposite sign of the
    predicted offset; the loss value is the same.)

    How the authors' code differs: it weights each point's error by its soft salient probability,
    ``sum_i p_i e_i / sum_i p_i``, so points near the click count more. The library offers both
    (``offset_loss(..., weighting="soft" | "mask")``); this exercise is eq. 3, the ``"mask"`` one.

What to implement
    ``offset_loss(pred_offset, xyz, waypoint_pos, target) -> scalar tensor``

    * ``pred_offset`` (B, N, 3), ``xyz`` (B, N, 3), ``waypoint_pos`` (B, 3), ``target`` (B, N) the
      soft salient map of exercise ``soft_salient_target``.
    * Per cloud: the squared error summed over x, y, z, averaged over the points with target > 0
      (exactly > 0: a tiny label such as 1e-6 still marks a salient point).
    * A cloud with no point with target > 0 contributes 0 (not 0 / 0 = NaN) and still counts in
      the batch mean.
    * Then the mean over the batch. The result must stay differentiable w.r.t. ``pred_offset``.

Evaluation criterion
    ``python -m sphinx_lab.exercises check offset_loss`` passes: the loss value matches the
    reference (``sphinx_lab.policies.losses.offset_loss(..., weighting="mask")``) to 1e-6 and its
    gradient w.r.t. ``pred_offset`` matches too, on random clouds and on the edge cases (an empty
    mask, a batch mixing empty and non-empty clouds, tiny but positive labels). The authors' soft
    weighting fails it, on purpose.

Expected time: 20 minutes.
"""

import torch


def offset_loss(pred_offset: torch.Tensor, xyz: torch.Tensor, waypoint_pos: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Masked offset loss (paper eq. 3); returns a scalar tensor."""
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # 1. offset target (B, N, 3) = xyz - waypoint_pos
    # 2. squared error per point (B, N), summed over x, y, z
    # 3. mask (B, N) = target > 0; mean of the error over the masked points of each cloud
    #    (a cloud with an empty mask gives 0, not NaN)
    # 4. mean over the batch
    raise NotImplementedError("YOUR CODE HERE: implement the masked offset loss")
    # -----------------------------------------------------------------------------------------
