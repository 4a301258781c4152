"""Solution: the soft salient target (see ``exercises/soft_salient_target.py``)."""

import torch


def soft_salient_target(xyz: torch.Tensor, click: torch.Tensor, radius: float = 0.05) -> torch.Tensor:
    """Soft salient map (B, N) from points ``xyz`` (B, N, 3) and clicks ``click`` (B, 3)."""
    d = torch.linalg.norm(xyz - click[:, None, :], dim=-1)  # (B, N)
    w = (radius - d).clamp(min=0.0)  # (B, N), 0 at and beyond the radius
    empty = w.sum(dim=1) <= 0  # (B,) clouds with no point within r
    nearest = torch.nn.functional.one_hot(d.argmin(dim=1), d.shape[1]).to(w.dtype)  # (B, N)
    w = torch.where(empty[:, None], nearest, w)
    return w / w.sum(dim=1, keepdim=True)
