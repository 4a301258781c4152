"""The losses of the SPHINX waypoint policy, one function each (paper section 3.2 and appendix A).

Notation (paper): ``c_i`` / ``phi_i`` is the position of point i, ``c_k`` the demonstrator's salient
click, ``r`` the saliency radius, ``xi`` the target waypoint position, ``hat`` a prediction.

Every function takes batched torch tensors and returns a scalar. The soft salient target ``p`` they
are trained against is a label, made by the dataset
(:func:`sphinx_lab.data.waypoint_dataset.soft_salient_target_np`). The waypoint terms take an
optional ``valid`` (B,) mask: samples with ``valid == 0`` (the *mode-only* samples taken at dense
or terminate steps, which carry no waypoint target) contribute nothing, and the term is averaged
over the valid samples only (0 when there are none). The total waypoint loss is the unweighted sum

    L_waypoint = L_salient + L_offset + L_rot + L_gripper + L_mode.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F


def _masked_mean(per_sample: torch.Tensor, valid: Optional[torch.Tensor]) -> torch.Tensor:
    """Mean of ``per_sample`` (B,) over the samples where ``valid`` (B,) is non-zero."""
    if valid is None:
        return per_sample.mean()
    w = valid.to(per_sample.dtype)
    per_sample = torch.where(w > 0, per_sample, torch.zeros_like(per_sample))  # a NaN in a masked sample stays out
    return (per_sample * w).sum() / w.sum().clamp(min=1.0)


def salient_loss(logits: torch.Tensor, target: torch.Tensor, valid: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Cross-entropy of the predicted salient distribution against the soft target (paper eq. 2)::

        L_salient = − sum_i p_i log p̂_i,     p̂ = softmax over the N points of the logits

    Args:
        logits: (B, N) one salient logit per point.
        target: (B, N) soft target (rows sum to 1), from
            :func:`sphinx_lab.data.waypoint_dataset.soft_salient_target_np`.
        valid: optional (B,) mask of samples that carry a waypoint target.
    """
    logp = F.log_softmax(logits.float(), dim=-1)  # (B, N)
    per_sample = -(target * logp).sum(dim=-1)  # (B,)
    return _masked_mean(per_sample, valid)


def offset_loss(
    pred_offset: torch.Tensor,
    xyz: torch.Tensor,
    waypoint_pos: torch.Tensor,
    target: torch.Tensor,
    valid: Optional[torch.Tensor] = None,
    weighting: str = "soft",
) -> torch.Tensor:
    """Offset regression on the salient points (paper eq. 3).

    Sign convention (the authors' code): the offset of point i is ``phi_i − xi`` (point minus
    waypoint), so the waypoint is recovered as ``point − offset``. The paper writes the equivalent
    ``||xi − phi_i − phî_i||²`` with the opposite sign of ``phî``; the loss value is the same.

    With the per-point squared error ``e_i = ||(phi_i − xi) − phî_i||²`` (summed over x, y, z):

    * ``weighting="soft"`` (default, the authors' code): the mean of ``e_i`` weighted by the soft
      salient weights, ``sum_i p_i e_i / sum_i p_i``. Points near the click count more.
    * ``weighting="mask"`` (the paper's eq. 3 as written): the plain mean of ``e_i`` over the
      points with ``p_i > 0``, ``sum_i 1{p_i>0} e_i / sum_i 1{p_i>0}``.

    A cloud with no weight at all (``p`` all zero: an empty mask) contributes 0 to the batch
    mean, with a zero gradient, never NaN; it still counts in the mean over the batch (use
    ``valid`` to leave a sample out). Positive weights, however small, divide exactly.

    Args:
        pred_offset: (B, N, 3) predicted offsets.
        xyz: (B, N, 3) point positions.
        waypoint_pos: (B, 3) target waypoint position ``xi``.
        target: (B, N) soft salient target ``p``.
        valid: optional (B,) mask of samples that carry a waypoint target.
        weighting: ``"soft"`` or ``"mask"``.
    """
    tgt = xyz - waypoint_pos[:, None, :]  # (B, N, 3)
    err = ((pred_offset.float() - tgt) ** 2).sum(dim=-1)  # (B, N)
    if weighting == "soft":
        w = target
    elif weighting == "mask":
        w = (target > 0).to(err.dtype)
    else:
        raise ValueError(f"offset weighting must be 'soft' or 'mask', got {weighting!r}")
    wsum = w.sum(dim=-1)  # (B,)
    # exact division wherever some weight is > 0 (however small); a cloud with no salient point gives 0, not 0/0
    per_sample = (w * err).sum(dim=-1) / torch.where(wsum > 0, wsum, torch.ones_like(wsum))  # (B,)
    return _masked_mean(per_sample, valid)


def rotation_loss(pred: torch.Tensor, target: torch.Tensor, valid: Optional[torch.Tensor] = None) -> torch.Tensor:
    """MSE on raw Euler angles (appendix A, ``L_rot = ||alpha − alphâ||²``).

    Like the authors' code this is the mean over the 3 angles (``nn.MSELoss``), i.e. the paper's
    squared norm divided by 3. The wrap-around at ±pi is ignored, as in the paper; the kit's
    ``tool_euler`` target keeps top-down grasps far from it.

    Args:
        pred, target: (B, 3) Euler angles (radians).
    """
    per_sample = ((pred.float() - target) ** 2).mean(dim=-1)  # (B,)
    return _masked_mean(per_sample, valid)


def position_loss(pred: torch.Tensor, target: torch.Tensor, valid: Optional[torch.Tensor] = None) -> torch.Tensor:
    """MSE of a directly regressed waypoint position (the Vanilla variants' translation token).

    Mean over x, y, z (``nn.MSELoss``), averaged over the valid samples.

    Args:
        pred, target: (B, 3) positions (metres).
    """
    per_sample = ((pred.float() - target) ** 2).mean(dim=-1)  # (B,)
    return _masked_mean(per_sample, valid)


def gripper_loss(logit: torch.Tensor, target: torch.Tensor, valid: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Binary cross-entropy of the gripper state (appendix A), on a logit::

        L_gripper = −[g log ĝ + (1 − g) log(1 − ĝ)],    ĝ = sigmoid(logit),  g = 1 open, 0 closed

    Args:
        logit: (B,) gripper logits.
        target: (B,) targets in [0, 1].
    """
    per_sample = F.binary_cross_entropy_with_logits(logit.float(), target.float(), reduction="none")  # (B,)
    return _masked_mean(per_sample, valid)


def mode_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood of the next mode (appendix A), ``L_mode = − log m̂``.

    Args:
        logits: (B, 3) mode logits (0 waypoint, 1 dense, 2 terminate).
        target: (B,) integer mode labels. Every sample counts (no mask).
    """
    return F.cross_entropy(logits.float(), target.long())
