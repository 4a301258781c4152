"""Solution: one deterministic DDIM step (see ``exercises/ddim_step.py``)."""

import torch


def ddim_step(
    x_t: torch.Tensor, eps: torch.Tensor, alpha_bar_t: float, alpha_bar_prev: float, clip_sample: bool = True
) -> torch.Tensor:
    """The sample at the earlier step, same shape as ``x_t`` (one DDIM update, eta = 0)."""
    x0 = (x_t - (1.0 - alpha_bar_t) ** 0.5 * eps) / alpha_bar_t**0.5  # the clean chunk the prediction implies
    if clip_sample:
        x0 = x0.clamp(-1.0, 1.0)  # the normalised actions live in [-1, 1]
    return alpha_bar_prev**0.5 * x0 + (1.0 - alpha_bar_prev) ** 0.5 * eps  # re-noised to the earlier step
