"""``alpha_sweep``: SPHINX's success as a function of the temporal-augmentation alpha.

The paper (appendix) states that alpha = 0.2 balances more training observations against
observations so late in a waypoint segment that the policy confuses the current target waypoint
with the next one; alpha = 0 trains on waypoint steps only, alpha = 1 on whole segments.
"""

from ablations import ALPHA0_MIN_STEPS, CAN, SPHINX, SQUARE
from sphinx_lab.ablation import Ablation, Axis, Check, Curve, Table, setter

ALPHAS = [0.0, 0.1, 0.2, 0.5, 1.0]
# every alpha trains at least the alpha = 0 floor (ablations.ALPHA0_MIN_STEPS), so that a budget's
# cut epochs do not starve the small-alpha cells; it changes nothing where the epochs give more steps
ALPHA_MODS = [
    setter(f"alpha{a:g}", {"train.data.alpha": a, "train.optim.min_steps": ALPHA0_MIN_STEPS}, label=f"α = {a:g}") for a in ALPHAS
]

ABLATION = Ablation(
    name="alpha_sweep",
    description="SPHINX with temporal-augmentation alpha in {0, 0.1, 0.2, 0.5, 1.0} on Can and Square, as a curve",
    axes=[Axis("task", [CAN, SQUARE]), Axis("method", [SPHINX]), Axis("alpha", ALPHA_MODS)],
    table=Table(rows=["alpha"], cols=["task", "method"], title="SPHINX vs temporal-augmentation alpha"),
    paper={
        ("can", "sphinx", "alpha0"): 77.5,
        ("can", "sphinx", "alpha0.2"): 93.5,
        ("square", "sphinx", "alpha0"): 75.5,
        ("square", "sphinx", "alpha0.2"): 86.5,
    },
    paper_source="alpha 0 and 0.2 from the paper's appendix table 'Waypoint Policy Ablations'; the paper "
    "reports no other alpha (n/a).",
    curve=Curve(x="alpha", field="train.data.alpha", lines="task", label="temporal-augmentation α", mark=0.2),
    checks=[
        Check(
            "alpha = 0.2 ≥ alpha = 0",
            [("can-sphinx-alpha0.2", "can-sphinx-alpha0"), ("square-sphinx-alpha0.2", "square-sphinx-alpha0")],
        ),
        Check(
            "alpha = 0.2 ≥ alpha = 1 (late observations confuse the target)",
            [("can-sphinx-alpha0.2", "can-sphinx-alpha1"), ("square-sphinx-alpha0.2", "square-sphinx-alpha1")],
        ),
    ],
)
