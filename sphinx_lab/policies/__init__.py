"""The policies: the SPHINX waypoint policy, the dense diffusion policy and the baselines."""


def count_parameters(model) -> int:
    """Number of parameters of a torch module (every policy's model)."""
    return int(sum(p.numel() for p in model.parameters()))
