"""Exercise: one deterministic DDIM step of the dense diffusion policy (no notebook yet).

Goal
    See how the dense policy turns noise into an action chunk. At inference it starts from pure
    noise and takes 10 DDIM steps (Song et al., 2021; ``eta = 0``: no fresh noise). Each step asks
    the network for the noise ``eps`` in the current sample ``x_t``, computes the clean chunk this
    implies, clips it to the range of the normalised actions and noises it again, less, to the
    earlier step. ``alpha_bar`` (ᾱ) is the cumulative product of the schedule's ``1 - beta``: the
    share of signal left at a step (1 = clean).

What to implement
    ``ddim_step(x_t, eps, alpha_bar_t, alpha_bar_prev, clip_sample) -> x_prev``

    * ``x_t``, ``eps``: torch tensors of one shape, e.g. (B, 16, 8); ``alpha_bar_t`` and
      ``alpha_bar_prev``: floats, ᾱ at the current step and at the step the update goes to
      (``alpha_bar_prev = 1`` at the last step); ``clip_sample``: bool.
    * The clean estimate: ``x0 = (x_t - sqrt(1 - alpha_bar_t) * eps) / sqrt(alpha_bar_t)``.
    * If ``clip_sample``: clip ``x0`` (not the result) to [-1, 1].
    * Return ``sqrt(alpha_bar_prev) * x0 + sqrt(1 - alpha_bar_prev) * eps``: the direction
      term uses the network's ``eps`` as given, even when ``x0`` was clipped.

Evaluation criterion
    ``python -m sphinx_lab.exercises check ddim_step`` passes: your ``x_prev`` matches
    ``sphinx_lab.policies.dense.ddim_step`` (itself equal to diffusers' ``DDIMScheduler.step``
    with ``eta=0``) to 1e-5 on random chunks at steps of the policy's ``squaredcos_cap_v2``
    schedule and on the edge cases (the last step, clipping on and off, eps = 0, a very noisy step).

Expected time: 15 minutes.
"""

import torch


def ddim_step(
    x_t: torch.Tensor, eps: torch.Tensor, alpha_bar_t: float, alpha_bar_prev: float, clip_sample: bool = True
) -> torch.Tensor:
    """The sample at the earlier step, same shape as ``x_t`` (one DDIM update, eta = 0)."""
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # 1. the clean estimate x0 from x_t and eps
    # 2. clip x0 to [-1, 1] if clip_sample
    # 3. noise x0 again to the earlier step with the same eps
    raise NotImplementedError("YOUR CODE HERE: implement one DDIM step")
    # -----------------------------------------------------------------------------------------
