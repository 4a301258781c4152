"""``waypoint``: the right panel of the paper's results figure (waypoint-mode tasks).

{DP, DP3, Vanilla, Vanilla (+ Aux SP), SPHINX} on Can, Square and Drawer, every waypoint policy
with temporal augmentation (alpha = 0.2), as in the paper. The diffusion-policy rows are the
baselines of :mod:`sphinx_lab.train_baselines` (docs/baselines.md): DP on the images of both
external cameras and the wrist camera (its datasets are generated with ``store_external_rgb``, so
they are separate files from the waypoint rows' with the same seeds), DP3 on the stored point
clouds. Both are dense-only policies: they run the whole episode at the demonstrations' speed,
within the same step cap (the task's ``max_steps``). Each row trains with its own policy's preset
of the budget's name (``teach`` for the teach / cpu budgets): the waypoint rows' epochs override
does not reach them; their training steps and wall time are in each cell's ``eval.json``
(``train_result``, ``timing``).
"""

from ablations import CAN, DRAWER, SPHINX, SQUARE, VANILLA, VANILLA_AUXSP, demo_budget
from sphinx_lab.ablation import Ablation, Axis, Bars, Check, Table, setter

DP = setter("dp", {"policy": "dp", "gen.store_external_rgb": True}, label="Diffusion Policy")
"""DP on three cameras (two external + wrist): its demos store the external cameras' images."""
DP3 = setter("dp3", {"policy": "dp3"}, label="3D Diffusion Policy")
"""DP3 on the stored fused, cropped point cloud."""

DEMO = demo_budget(
    {"method": ["vanilla", "sphinx"], "task": ["drawer"]},
    est_train_s=500.0,
    overrides={"train.optim.epochs": 140, "train.optim.steps": None, "eval.max_decisions": 15},
)
"""What `make demo` runs: the Drawer, SPHINX against Vanilla (alpha 0.2), one seed (0), 30 episodes
per cell, the teach model trained the teach budget's 140 epochs of 20 demos (700 steps). Measured:
29/30 against Vanilla's 21/30 (p = 0.006) in 6.2 min on 2 AVX-512 cores; at 120 and 80 epochs the
two were level (benchmarks/results/waypoint_demo*/, docs/ablations.md)."""

ABLATION = Ablation(
    name="waypoint",
    description="DP / DP3 / Vanilla / Vanilla+AuxSP / SPHINX on Can, Square, Drawer (paper results figure, right)",
    axes=[Axis("method", [DP, DP3, VANILLA, VANILLA_AUXSP, SPHINX]), Axis("task", [CAN, SQUARE, DRAWER])],
    base={"train.data.alpha": 0.2},
    table=Table(rows=["method"], cols=["task"], title="Waypoint-only task evaluations"),
    paper={
        ("dp", "can"): 67.5,
        ("dp", "square"): 44.0,
        ("dp", "drawer"): 65.0,
        ("dp3", "can"): 56.0,
        ("dp3", "square"): 29.0,
        ("dp3", "drawer"): 65.0,
        ("vanilla", "can"): 70.0,
        ("vanilla", "square"): 13.0,
        ("vanilla", "drawer"): 40.0,
        ("vanilla_auxsp", "can"): 78.0,
        ("vanilla_auxsp", "square"): 65.5,
        ("vanilla_auxsp", "drawer"): 55.0,
        ("sphinx", "can"): 93.5,
        ("sphinx", "square"): 86.5,
        ("sphinx", "drawer"): 95.0,
    },
    paper_source="the table 'Waypoint-Only Task Evaluations' that is commented out in the paper's LaTeX source "
    "next to the results figure (the figure itself is an image); its Can and Square rows equal the "
    "appendix table's 'w/ Temp. Aug.' row. The paper's Drawer is a real-robot task; ours is a "
    "simulated analogue, so that column compares loosely.",
    bars=Bars(panel=None, x="task", hue="method"),
    budgets={"demo": DEMO},
    checks=[
        Check("SPHINX ≥ Vanilla on every task", [(f"sphinx-{t}", f"vanilla-{t}") for t in ("can", "square", "drawer")]),
        Check(
            "SPHINX ≥ Vanilla (+ Aux SP) ≥ Vanilla on every task",
            [(f"sphinx-{t}", f"vanilla_auxsp-{t}") for t in ("can", "square", "drawer")]
            + [(f"vanilla_auxsp-{t}", f"vanilla-{t}") for t in ("can", "square", "drawer")],
        ),
        Check(
            "SPHINX ≥ DP and SPHINX ≥ DP3 on every task",
            [(f"sphinx-{t}", f"{b}-{t}") for b in ("dp", "dp3") for t in ("can", "square", "drawer")],
        ),
    ],
)
