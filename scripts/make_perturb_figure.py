"""Make ``docs/img/perturbations.png``: one external camera's view of each task, in distribution
and under the ``ood`` ablation's evaluation-time perturbations (``sphinx_lab.perturb``).

    .venv/bin/python scripts/make_perturb_figure.py                    # PyBullet, seed 0
    .venv/bin/python scripts/make_perturb_figure.py --backend maniskill --seed 3
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

import tyro

from sphinx_lab import io


@dataclass
class FigureConfig:
    """Options of the perturbation figure."""

    tasks: List[str] = field(default_factory=lambda: ["drawer", "cup_stack", "can"])
    """Tasks, one row each."""
    backend: str = "pybullet"
    """Simulator backend that renders the images."""
    seed: int = 0
    """Initial state pictured (the same in every column)."""
    size: int = 192
    """Image side (pixels)."""
    out: str = "docs/img/perturbations.png"
    """PNG to write."""


def main(cfg: FigureConfig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sphinx_lab import tasks
    from sphinx_lab.perturb import PerturbConfig, perturb
    from sphinx_lab.sim.base import SimConfig, make_backend

    columns = [
        ("in distribution", PerturbConfig()),
        ("viewpoint 30°", PerturbConfig(camera_azimuth_deg=30.0)),
        ("viewpoint 60°", PerturbConfig(camera_azimuth_deg=60.0)),
        ("5 distractors", PerturbConfig(distractors=5)),
    ]
    fig, axes = plt.subplots(len(cfg.tasks), len(columns) + 1, figsize=(2.3 * (len(columns) + 1), 2.3 * len(cfg.tasks)))
    for r, name in enumerate(cfg.tasks):
        cols = columns + (
            [("drawer 6 cm lower", PerturbConfig(shift={"cabinet": (0.0, 0.0, -0.06)}))] if name == "drawer" else []
        )
        for c, (title, pc) in enumerate(cols):
            spec = perturb(tasks.get(name), pc)
            with make_backend(cfg.backend, spec, SimConfig(camera_size=cfg.size)) as sim:
                sim.reset(cfg.seed)
                axes[r, c].imshow(sim.render_rgb(spec.scene().external_cameras()[0].name))
            axes[r, c].set_title(f"{name}: {title}", fontsize=8)
        for ax in axes[r]:
            ax.axis("off")
    fig.tight_layout()
    with io.atomic_path(cfg.out) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    main(tyro.cli(FigureConfig))
