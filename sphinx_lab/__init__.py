"""sphinx-lab: a simulation-first teaching and ablation kit for SPHINX hybrid imitation learning."""

__version__ = "0.1.0"
