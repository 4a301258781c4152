"""``hybrid``: SPHINX with its dense phase against SPHINX with waypoints only, on the precise tasks.

{SPHINX waypoint-only, SPHINX hybrid} x {Cup Stack, Peg Insert}. The hybrid cells train the
waypoint policy *and* the dense diffusion policy on the hybrid demonstrations (a bundle,
``sphinx_lab.train_hybrid``) and run them with the mode-switching executor
(``sphinx_lab.hybrid``). The waypoint-only cells train the same waypoint policy on the tasks'
waypoint-only demonstrations (``solve_waypoint_only``: the object placed as precisely as a point
cloud resolves, with no dense phase) and run it waypoint-only.

The paper gives its hybrid-task results in a figure, not as numbers, so this report compares
orderings: the hybrid SPHINX should beat the waypoint-only one wherever the last centimetre
decides.

The baselines (:mod:`sphinx_lab.train_baselines`, docs/baselines.md) train on the same hybrid
demonstrations, generated with the external cameras' images (``store_external_rgb``; a separate
file from the SPHINX rows', with the same seeds and demonstrator): DP (three cameras) runs
dense-only for the whole episode within the same step cap; HYDRA (one image encoder shared by the
three cameras, dense, waypoint and mode heads) runs through the same hybrid executor as SPHINX.
Each trains with its own preset of the budget's name (``teach`` for the teach budget); its steps
and wall time are in each cell's ``eval.json`` (``train_result``, ``timing``).
"""

from ablations import teach_two_seeds
from sphinx_lab.ablation import Ablation, Axis, Bars, Check, Table, setter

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
DP = setter("dp", {"policy": "dp", "gen.store_external_rgb": True}, label="Diffusion Policy")
"""Diffusion Policy on three cameras, dense-only for the whole episode."""
HYDRA = setter("hydra", {"policy": "hydra", "gen.store_external_rgb": True}, label="HYDRA")
"""HYDRA: a shared image encoder, dense / waypoint / mode heads, the same hybrid executor."""

TEACH = teach_two_seeds(est_gen_s_per_demo=4.0, est_train_s=1500.0, est_eval_s_per_episode=6.0)
"""teach: 2 seeds x 50 episodes per cell (>= 100), the teach waypoint model for 140 epochs and the
teach dense model (3000 steps)."""

ABLATION = Ablation(
    name="hybrid",
    description="SPHINX hybrid (waypoints + dense policy) vs SPHINX waypoint-only, DP and HYDRA on Cup Stack and Peg Insert",
    axes=[Axis("method", [WAYPOINT_ONLY, HYBRID, DP, HYDRA]), Axis("task", [CUP_STACK, PEG_INSERT])],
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
        ),
        Check("SPHINX hybrid ≥ DP", [("hybrid-cup_stack", "dp-cup_stack"), ("hybrid-peg_insert", "dp-peg_insert")]),
        Check("SPHINX hybrid ≥ HYDRA", [("hybrid-cup_stack", "hydra-cup_stack"), ("hybrid-peg_insert", "hydra-peg_insert")]),
    ],
)
