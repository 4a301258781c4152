"""``loss_weight``: how the weight of the position terms decides the Vanilla-against-SPHINX ordering.

The paper sums its losses unweighted: the position MSE (Vanilla's translation token, SPHINX's
offsets) is in square metres, so beside the salient cross-entropy it is tiny. The CPU presets
weight the position terms 1000x so that a small model on a short schedule learns them. This
ablation runs SPHINX and Vanilla (with temporal augmentation, alpha 0.2) at the paper's weight 1
and at the teach preset's 1000, on Can and Square.

The lesson: Vanilla reads the waypoint's position from one regression token, so its whole
position signal is the weighted MSE; SPHINX reads it from the salient point (a classification,
weighted 1 either way) plus a short offset. A small weight starves Vanilla much more than SPHINX,
so the gap between them depends on a hyper-parameter the paper fixes implicitly.
"""

from ablations import CAN, SPHINX, SQUARE, VANILLA, demo_budget
from sphinx_lab.ablation import Ablation, Axis, Bars, Check, Table, setter

W1 = setter("w1", {"train.policy.position_loss_weight": 1.0}, label="weight 1 (paper)")
"""The paper's unweighted sum."""
W1000 = setter("w1000", {"train.policy.position_loss_weight": 1000.0}, label="weight 1000 (teach)")
"""The teach preset's weight."""

DEMO = demo_budget(
    {"weight": ["w1"]}, est_train_s=480.0, max_tasks=1, overrides={"eval.max_decisions": 15, "train.optim.steps": 600}
)
"""A `make demo` candidate: Can, SPHINX against Vanilla at the paper's weight 1 (alpha 0.2), one
seed, 30 episodes per cell, the teach model trained 600 steps to fit ten minutes on 2 cores. Measured:
0/30 against 0/30 (600 steps are too few at weight 1; docs/ablations.md), so `make demo` runs smoke."""

ABLATION = Ablation(
    name="loss_weight",
    description="The position-loss weight (paper 1 vs teach 1000) for SPHINX and Vanilla (alpha 0.2) on Can and Square",
    axes=[Axis("task", [CAN, SQUARE]), Axis("method", [VANILLA, SPHINX]), Axis("weight", [W1, W1000])],
    base={"train.data.alpha": 0.2},
    table=Table(rows=["weight"], cols=["task", "method"], title="Success against the position-loss weight"),
    paper={
        ("can", "vanilla", "w1"): 70.0,
        ("can", "sphinx", "w1"): 93.5,
        ("square", "vanilla", "w1"): 13.0,
        ("square", "sphinx", "w1"): 86.5,
    },
    paper_source="the w/ Temp. Aug. row of the paper's appendix table 'Waypoint Policy Ablations' (its losses are "
    "summed unweighted: weight 1); the paper has no weight-1000 run (n/a).",
    bars=Bars(panel="task", x="method", hue="weight"),
    budgets={"demo": DEMO},
    checks=[
        Check(
            "SPHINX ≥ Vanilla at the paper's weight 1",
            [("can-sphinx-w1", "can-vanilla-w1"), ("square-sphinx-w1", "square-vanilla-w1")],
        ),
        Check(
            "SPHINX ≥ Vanilla at weight 1000",
            [("can-sphinx-w1000", "can-vanilla-w1000"), ("square-sphinx-w1000", "square-vanilla-w1000")],
        ),
        Check(
            "Vanilla gains more from weight 1000 than SPHINX does (Vanilla w1000 ≥ Vanilla w1)",
            [("can-vanilla-w1000", "can-vanilla-w1"), ("square-vanilla-w1000", "square-vanilla-w1")],
        ),
    ],
)
