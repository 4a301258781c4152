"""``speed``: execution speed. SPHINX's waypoint controller run faster than the demonstrations, against DP.

{SPHINX at 1x, 2x, 3x the demonstrations' controller speed, DP at its recorded speed} x {Cup Stack,
Can}. The speed is an *evaluation-time* setting (``eval.speed``: the linear controller's step, 1 cm
at 1x, 2 cm at 2x), so the three SPHINX columns evaluate one trained model per task and seed (the
sweep's shared models). SPHINX is the hybrid policy on Cup Stack: only its waypoint phases speed
up, its dense phase runs the predicted chunks as recorded. DP is a dense policy: its steps are the
demonstrations' steps, so it runs at its recorded speed.

The report adds the time to success: the mean control steps of the successful episodes, in seconds
at the paper's 10 Hz, and the speed-up over DP. The paper: a 2x controller finishes Cup Stack in
9.2 s against DP's 15.6 s, 1.7x faster with success kept, and faster still starts to fail.
"""

from ablations import CAN, teach_two_seeds
from ablations.ood import CUP_STACK, DP, sphinx
from sphinx_lab.ablation import Ablation, Axis, Bars, Check, Modifier, Table, Times, setter

SPHINX_1X = setter("sphinx_1x", {"eval.speed": 1.0}, label="SPHINX 1x")
"""SPHINX at the demonstrations' controller speed."""
SPHINX_2X = setter("sphinx_2x", {"eval.speed": 2.0}, label="SPHINX 2x")
"""SPHINX with twice the controller's step (the paper's 2x)."""
SPHINX_3X = setter("sphinx_3x", {"eval.speed": 3.0}, label="SPHINX 3x")
"""SPHINX at three times: where faster execution starts to fail."""

TEACH = teach_two_seeds(est_gen_s_per_demo=4.0, est_train_s=1500.0, est_eval_s_per_episode=6.0)
"""teach: 2 seeds x 50 episodes per cell (>= 100); one SPHINX training per task and seed, shared
by its three speeds."""


def _sphinx_at(speed_mod):
    """SPHINX (hybrid on Cup Stack, waypoint on Can) with the speed modifier ``speed_mod``."""

    def fn(cfg):
        sphinx(cfg)
        speed_mod(cfg)

    return Modifier(fn, speed_mod.name, speed_mod.label)


ABLATION = Ablation(
    name="speed",
    description="Execution speed: SPHINX with its controller at 1x / 2x / 3x against DP at its recorded speed "
    "(paper speed result)",
    axes=[
        Axis("task", [CUP_STACK, CAN]),
        Axis("method", [_sphinx_at(SPHINX_1X), _sphinx_at(SPHINX_2X), _sphinx_at(SPHINX_3X), DP]),
    ],
    table=Table(rows=["method"], cols=["task"], title="Execution speed"),
    paper={},
    paper_source="the paper reports speed for Cup Stack only, as times (a 2x controller: 9.2 s against DP's 15.6 s, "
    "success kept), not as success rates; the time-to-success table below is what to compare with it.",
    budgets={"teach": TEACH},
    bars=Bars(panel=None, x="task", hue="method"),
    times=Times(axis="method", ref="dp"),
    checks=[
        Check(
            "SPHINX 2x within 10 points of SPHINX 1x",
            [("cup_stack-sphinx_2x", "cup_stack-sphinx_1x"), ("can-sphinx_2x", "can-sphinx_1x")],
            margin=10.0,
        ),
        Check("SPHINX 2x ≥ DP", [("cup_stack-sphinx_2x", "cup_stack-dp"), ("can-sphinx_2x", "can-dp")]),
        Check(
            "SPHINX 1x ≥ SPHINX 3x (faster starts to fail)",
            [("cup_stack-sphinx_1x", "cup_stack-sphinx_3x"), ("can-sphinx_1x", "can-sphinx_3x")],
        ),
    ],
)
