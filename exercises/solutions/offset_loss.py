"""Solution: the masked offset loss, paper eq. 3 (see ``exercises/offset_loss.py``)."""

import torch


def offset_loss(pred_offset: torch.Tensor, xyz: torch.Tensor, waypoint_pos: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Masked offset loss (paper eq. 3); returns a scalar tensor."""
    offset_target = xyz - waypoint_pos[:, None, :]  # (B, N, 3) point minus waypoint
    err = ((pred_offset - offset_target) ** 2).sum(dim=-1)  # (B, N)
    mask = (target > 0).to(err.dtype)  # (B, N) the salient points
    # (B,) equal weights; a cloud with no salient point contributes 0 (the count is clamped to >= 1, so no 0 / 0)
    per_cloud = (mask * err).sum(dim=-1) / mask.sum(dim=-1).clamp(min=1.0)
    return per_cloud.mean()
