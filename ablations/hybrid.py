"""``hybrid``: SPHINX with its dense phase against SPHINX with waypoints only, on the precise tasks.

{SPHINX waypoint-only, SPHINX hybrid} x {Cup Stack, Peg Insert}. The hybrid cells train the
waypoint policy *and* the dense diffusion policy on the hybrid demonstrations (a bundle,
``sphinx_lab.train_hybrid``) and run them with the mode-switching executor
(``sphinx_lab.hybrid``). The waypoint-only cells train the same waypoint policy on the tasks'
waypoint-only demonstrations (``solve_waypoint_only``: the object placed as precisely as a point
cloud resolves, with no dense phase) and run it waypoint-only.

The paper gives its hybrid-task results in a figure, not as numbers, so this report compares
orderings: the hybrid SPHINX should beat the waypoint-only one wherever the last centimetre
decides. The DP and HYDRA columns come with the baselines.
"""

from sphinx_lab.ablation import Ablation, Axis, Bars, Budget, Check, Table, setter

CUP_STACK = setter("cup_stack", {"task": "cup_stack", "demos": 30}, label="Cup Stack (30 demos)")
"""Cup Stack with the paper's 30 demos."""
PEG_INSERT = setter("peg_insert", {"task": "peg_insert", "demos": 30}, label="Peg Insert (30 demos)")
"""Peg insertion with 30 demos (the paper's Coffee pod insertion had 60)."""

WAYPOINT_ONLY = setter(
    "waypoint_only",
    {"policy": "waypoint", "gen.demonstrator": "waypoint_only", "gen.max_attempts_factor": 20.0},
    label="SPHINX (waypoint only)",
)
"""The waypoint policy on waypoint-only demos (those that happened to succeed are kept)."""
HYBRID = setter("hybrid", {"policy": "hybrid"}, label="SPHINX (hybrid)")
"""The waypoint policy plus the dense policy, switched by the predicted mode."""

TEACH = Budget(
    "teach",
    preset="teach",
    seeds=2,
    eval_episodes=50,
    overrides={"eval.max_decisions": 15, "train.optim.steps": None, "train.optim.epochs": 140},
    est_gen_s_per_demo=4.0,
    est_train_s=1500.0,
    est_eval_s_per_episode=6.0,
)
"""teach: 2 seeds x 50 episodes per cell (>= 100), the teach waypoint model for 140 epochs and the
teach dense model (3000 steps)."""

ABLATION = Ablation(
    name="hybrid",
    description="SPHINX hybrid (waypoints + dense policy) vs SPHINX waypoint-only on Cup Stack and Peg Insert",
    axes=[Axis("method", [WAYPOINT_ONLY, HYBRID]), Axis("task", [CUP_STACK, PEG_INSERT])],
    base={"train.data.alpha": 0.2, "train.policy.method": "sphinx"},
    table=Table(rows=["method"], cols=["task"], title="Hybrid tasks: the dense phase"),
    paper={},
    paper_source="the paper reports its hybrid tasks (Cup Stack, Coffee, Train Track; real robot) in a figure "
    "only, so there are no numbers to put beside these cells; the ordering checks stand in for them.",
    budgets={"teach": TEACH},
    bars=Bars(panel=None, x="task", hue="method"),
    checks=[
        Check(
            "SPHINX hybrid ≥ SPHINX waypoint-only",
            [("hybrid-cup_stack", "waypoint_only-cup_stack"), ("hybrid-peg_insert", "waypoint_only-peg_insert")],
        )
    ],
)
