"""``temporal_aug``: the paper's appendix table "Waypoint Policy Ablations".

{Vanilla, Vanilla (+ Aux SP), SPHINX} x {w/o, w/ temporal augmentation (alpha 0 / 0.2)} x
{Can (20 demos), Square (50 demos)}. Temporal augmentation trains on the observations of the
first ``alpha * k`` interpolation steps of each waypoint segment with that segment's target.
"""

from ablations import CAN, NO_TA, SQUARE, TA, WAYPOINT_METHODS, demo_budget
from sphinx_lab.ablation import Ablation, Axis, Bars, Check, Table

DEMO = demo_budget({"method": ["vanilla", "sphinx"], "ta": ["ta"]}, est_train_s=400.0, max_tasks=1)
"""`make demo`: Can, SPHINX against Vanilla with temporal augmentation, one seed, 30 episodes per
cell, the teach preset; the paper's headline gap in about ten minutes on 2 cores."""

ABLATION = Ablation(
    name="temporal_aug",
    description="Temporal augmentation (alpha 0 vs 0.2) for Vanilla / Vanilla+AuxSP / SPHINX on Can and Square "
    "(paper appendix table)",
    axes=[Axis("task", [CAN, SQUARE]), Axis("method", WAYPOINT_METHODS), Axis("ta", [NO_TA, TA])],
    table=Table(rows=["ta"], cols=["task", "method"], title="Waypoint Policy Ablations"),
    paper={
        ("can", "vanilla", "no_ta"): 68.0,
        ("can", "vanilla_auxsp", "no_ta"): 70.0,
        ("can", "sphinx", "no_ta"): 77.5,
        ("can", "vanilla", "ta"): 70.0,
        ("can", "vanilla_auxsp", "ta"): 78.0,
        ("can", "sphinx", "ta"): 93.5,
        ("square", "vanilla", "no_ta"): 8.0,
        ("square", "vanilla_auxsp", "no_ta"): 68.0,
        ("square", "sphinx", "no_ta"): 75.5,
        ("square", "vanilla", "ta"): 13.0,
        ("square", "vanilla_auxsp", "ta"): 65.5,
        ("square", "sphinx", "ta"): 86.5,
    },
    paper_source="the paper's appendix table 'Waypoint Policy Ablations' (Robomimic Can / Square, human "
    "waypoint-mode demos, 100 evaluation episodes).",
    bars=Bars(panel="task", x="method", hue="ta"),
    budgets={"demo": DEMO},
    checks=[
        Check("SPHINX ≥ Vanilla (w/ TA)", [("can-sphinx-ta", "can-vanilla-ta"), ("square-sphinx-ta", "square-vanilla-ta")]),
        Check(
            "SPHINX with temporal augmentation ≥ SPHINX without",
            [("can-sphinx-ta", "can-sphinx-no_ta"), ("square-sphinx-ta", "square-sphinx-no_ta")],
        ),
        Check(
            "Square (w/ TA): SPHINX ≥ Vanilla (+ Aux SP) ≥ Vanilla",
            [("square-sphinx-ta", "square-vanilla_auxsp-ta"), ("square-vanilla_auxsp-ta", "square-vanilla-ta")],
        ),
    ],
)
