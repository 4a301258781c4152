"""sphinx-lab: a simulation-first teaching and ablation kit for SPHINX hybrid imitation learning."""

__version__ = "0.1.0"
"""The package version: the one place it is set (setup.cfg reads it with ``version = attr: sphinx_lab.__version__``)."""
