"""``waypoint``: the right panel of the paper's results figure (waypoint-mode tasks).

{DP, DP3, Vanilla, Vanilla (+ Aux SP), SPHINX} on Can, Square and Drawer, every waypoint policy
with temporal augmentation (alpha = 0.2), as in the paper. The diffusion-policy columns (DP on
images, DP3 on point clouds) are marked *not run* until those baselines exist in sphinx-lab: the
table never shows a number that was not run.
"""

from ablations import CAN, DRAWER, SPHINX, SQUARE, VANILLA, VANILLA_AUXSP
from sphinx_lab.ablation import Ablation, Axis, Bars, Check, Table, setter

DP = setter(
    "dp",
    {"policy": "dp", "runnable": False, "not_run_reason": "the image diffusion-policy baseline is not in sphinx-lab yet"},
    label="Diffusion Policy",
)
DP3 = setter(
    "dp3",
    {"policy": "dp3", "runnable": False, "not_run_reason": "the 3D diffusion-policy baseline is not in sphinx-lab yet"},
    label="3D Diffusion Policy",
)

ABLATION = Ablation(
    name="waypoint",
    description="Vanilla / Vanilla+AuxSP / SPHINX (+ DP, DP3 when they exist) on Can, Square, Drawer "
    "(paper results figure, right)",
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
    checks=[
        Check(
            "SPHINX ≥ Vanilla (+ Aux SP) ≥ Vanilla on every task",
            [(f"sphinx-{t}", f"vanilla_auxsp-{t}") for t in ("can", "square", "drawer")]
            + [(f"vanilla_auxsp-{t}", f"vanilla-{t}") for t in ("can", "square", "drawer")],
        )
    ],
)
