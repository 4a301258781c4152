"""``spatial``: how the width of the task distribution treats SPHINX and Vanilla.

Robomimic's Can (the paper's) puts the can anywhere in a small start bin with both bins fixed;
``can_wide`` spreads the can over 22 x 22 cm and moves the target bin too. A policy that regresses
the waypoint position from a global token (Vanilla) can get far on a narrow distribution by
memorising; one that reads it off the salient point in the cloud (SPHINX) should hold up when the
objects move. Every method uses temporal augmentation (alpha = 0.2). The paper reports the
narrow column only.
"""

from ablations import CAN, CAN_WIDE, SPHINX, VANILLA, demo_budget
from sphinx_lab.ablation import Ablation, Axis, Bars, Check, Table

DEMO = demo_budget({"task": ["can_wide"]}, est_train_s=500.0)
"""`make demo`: SPHINX against Vanilla on the wide Can distribution, one seed, 30 episodes per cell,
the teach preset: the lesson of salient points in about ten minutes on 2 cores."""

ABLATION = Ablation(
    name="spatial",
    description="SPHINX vs Vanilla (alpha 0.2) on the paper's narrow Can distribution and on a wide one",
    axes=[Axis("method", [VANILLA, SPHINX]), Axis("task", [CAN, CAN_WIDE])],
    base={"train.data.alpha": 0.2},
    table=Table(rows=["method"], cols=["task"], title="Success against the width of the task distribution"),
    paper={("vanilla", "can"): 70.0, ("sphinx", "can"): 93.5},
    paper_source="the Can column of the paper's appendix table 'Waypoint Policy Ablations' (w/ Temp. Aug.); "
    "the paper has no wide distribution (n/a).",
    budgets={"demo": DEMO},
    bars=Bars(panel=None, x="task", hue="method"),
    checks=[
        Check("SPHINX ≥ Vanilla on the wide distribution", [("sphinx-can_wide", "vanilla-can_wide")]),
        Check("SPHINX ≥ Vanilla on the paper's distribution", [("sphinx-can", "vanilla-can")]),
    ],
)
