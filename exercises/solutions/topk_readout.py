"""Solution: the top-k waypoint read-out (see ``exercises/topk_readout.py``)."""

import torch


def topk_readout(xyz: torch.Tensor, logits: torch.Tensor, offsets: torch.Tensor, k: int = 3) -> torch.Tensor:
    """Waypoint position (3,) from one cloud's points (N, 3), salient logits (N,) and offsets (N, 3)."""
    idx = torch.topk(logits, min(int(k), logits.shape[0])).indices  # (k,)
    candidates = xyz[idx] - offsets[idx]  # (k, 3) one waypoint guess per salient point
    return candidates.mean(dim=0)
