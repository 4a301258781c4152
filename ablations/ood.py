"""``ood``: the paper's generalization table: SPHINX against Diffusion Policy off the training distribution.

{SPHINX, SPHINX trained on demos with distractors, DP} x {Drawer, Cup Stack, Can} x {in
distribution, unseen drawer height, a novel viewpoint at 15 / 30 / 60 degrees, 1 / 3 / 5
distractors}. Every column's perturbation is an *evaluation-time* config (``eval.perturb``,
:mod:`sphinx_lab.perturb`): a model is trained once per (task, method, seed), on the unperturbed
task except in the distractor-demos row, and every column evaluates that same model (the sweep's
shared models, ``<out>/models``), on the same initial states, paired episode by episode.

* SPHINX is the hybrid policy on Cup Stack (waypoints from the cloud, then the wrist-image dense
  policy) and the waypoint policy on Drawer and Can.
* *SPHINX, demos with distractors*: the same SPHINX, trained on demos recorded with 3 distractors
  (``gen.perturb``; other shapes and colours than the evaluation's), a training-time augmentation.
* DP sees the two external cameras and the wrist camera, dense-only for the whole episode.
* *Viewpoint*: both external cameras turn about the vertical axis through their target. SPHINX
  fuses its cloud in the world frame, so it sees the same scene from elsewhere; DP's images change.
* *Distractors*: random boxes and cylinders with random colours, on the table inside the crop box,
  5 cm clear of every task body.
* *Unseen height* (Drawer only): the cabinet 6 cm lower than in any demonstration (its bottom 0-8 cm
  above the table; the demonstrations span 6-14 cm).
"""

import dataclasses

from ablations import CAN, DRAWER, teach_two_seeds
from sphinx_lab.ablation import DEFAULT_BUDGETS, Ablation, Axis, Bars, Check, Curve, Table, modifier, setter
from sphinx_lab.ablation.cell import CellConfig
from sphinx_lab.perturb import PerturbConfig

CUP_STACK = setter("cup_stack", {"task": "cup_stack", "demos": 30}, label="Cup Stack (30 demos)")
"""Cup Stack with the paper's 30 demos (a hybrid task: SPHINX runs its dense phase)."""

HYBRID_TASKS = ("cup_stack", "peg_insert")
"""Tasks on which SPHINX is the hybrid policy (waypoint + dense)."""


@modifier(label="SPHINX")
def sphinx(cfg: CellConfig) -> None:
    """SPHINX: the hybrid bundle on a hybrid task, the waypoint policy elsewhere (alpha 0.2)."""
    cfg.train.policy.method = "sphinx"
    cfg.train.data.alpha = 0.2
    cfg.policy = "hybrid" if cfg.task in HYBRID_TASKS else "waypoint"


@modifier(label="SPHINX, demos with distractors")
def sphinx_dd(cfg: CellConfig) -> None:
    """SPHINX trained on demos recorded with 3 distractors on the table (``gen.perturb``), shapes and
    colours other than the evaluation's (perturb seed 1 against 0): does seeing clutter in
    training teach the salient head to ignore it?"""
    sphinx(cfg)
    cfg.gen.perturb = PerturbConfig(distractors=3, seed=1)


DP = setter("dp", {"policy": "dp", "gen.store_external_rgb": True}, label="Diffusion Policy")
"""Diffusion Policy on the two external cameras and the wrist camera, dense-only."""

IN_DIST = setter("in_dist", label="in distribution")
"""No perturbation: the training distribution."""


@modifier(label="unseen height")
def height(cfg: CellConfig) -> None:
    """The drawer's cabinet 6 cm lower than in any demonstration (Drawer only)."""
    if cfg.task and cfg.task != "drawer":
        cfg.runnable, cfg.not_run_reason = False, "the unseen-height column is the drawer's"
        return
    cfg.eval.perturb.shift = {"cabinet": (0.0, 0.0, -0.06)}


def viewpoint(deg: int):
    return setter(f"az{deg}", {"eval.perturb.camera_azimuth_deg": float(deg)}, label=f"viewpoint {deg}°")


def distractors(n: int):
    return setter(f"dist{n}", {"eval.perturb.distractors": n}, label=f"{n} distractor{'s' * (n > 1)}")


AZ15, AZ30, AZ60 = viewpoint(15), viewpoint(30), viewpoint(60)
DIST1, DIST3, DIST5 = distractors(1), distractors(3), distractors(5)

SMOKE = dataclasses.replace(
    DEFAULT_BUDGETS["smoke"],
    select={"method": ["sphinx", "dp"], "condition": ["in_dist", "height", "az30", "dist3"]},
    est_gen_s_per_demo=1.0,
    est_train_s=10.0,
    est_eval_s_per_episode=2.0,
)
"""smoke (CI): Drawer, 3 demos, the smoke models, SPHINX and DP, four columns, 2 episodes per cell."""

TEACH = teach_two_seeds(est_gen_s_per_demo=4.0, est_train_s=1500.0, est_eval_s_per_episode=8.0)
"""teach: 2 seeds x 50 episodes per cell (>= 100); one training per (task, method, seed), shared by
the eight evaluation columns; the teach waypoint model for 140 epochs, the teach dense model."""

ABLATION = Ablation(
    name="ood",
    description="Generalization: SPHINX vs DP under unseen drawer heights, novel viewpoints and distractors (paper OOD table)",
    axes=[
        Axis("task", [DRAWER, CUP_STACK, CAN]),
        Axis("method", [sphinx, sphinx_dd, DP]),
        Axis("condition", [IN_DIST, height, AZ15, AZ30, AZ60, DIST1, DIST3, DIST5]),
    ],
    table=Table(rows=["task", "method"], cols=["condition"], title="Generalization (evaluation-time perturbations)"),
    paper={
        ("drawer", "sphinx", "height"): 90.0,
        ("drawer", "dp", "height"): 40.0,
        ("drawer", "sphinx", "az30"): 90.0,
        ("drawer", "dp", "az30"): 10.0,
        ("cup_stack", "sphinx", "dist3"): 80.0,
        ("cup_stack", "dp", "dist3"): 10.0,
        ("cup_stack", "sphinx", "az30"): 90.0,
        ("cup_stack", "dp", "az30"): 0.0,
    },
    paper_source="the paper's OOD table (real robot, 10 trials per cell): Drawer at an unseen height 9/10 vs 4/10, "
    "Drawer from a novel viewpoint 9/10 vs 1/10, Cup Stack with visual distractors 8/10 vs 1/10, Cup Stack from "
    "a novel viewpoint 9/10 vs 0/10. The paper gives one novel viewpoint and one distractor set, without an "
    "angle or a count: its numbers stand beside the 30° and the 3-distractor columns here.",
    budgets={"smoke": SMOKE, "teach": TEACH},
    bars=Bars(panel="task", x="condition", hue="method"),
    curve=Curve(
        x="condition",
        field="eval.perturb.camera_azimuth_deg",
        lines="method",
        label="camera azimuth change (degrees)",
        only=["in_dist", "az15", "az30", "az60"],
    ),
    checks=[
        Check(
            "SPHINX ≥ DP under a 30° viewpoint change",
            [(f"{t}-sphinx-az30", f"{t}-dp-az30") for t in ("drawer", "cup_stack", "can")],
        ),
        Check(
            "SPHINX keeps ≥ 80 % of its in-distribution success under a 30° viewpoint change",
            [(f"{t}-sphinx-az30", f"{t}-sphinx-in_dist") for t in ("drawer", "cup_stack", "can")],
            ratio=0.8,
        ),
        Check("SPHINX ≥ DP with 3 distractors", [(f"{t}-sphinx-dist3", f"{t}-dp-dist3") for t in ("drawer", "cup_stack", "can")]),
        Check(
            "Demos with distractors: SPHINX trained on them ≥ SPHINX with 3 distractors",
            [(f"{t}-sphinx_dd-dist3", f"{t}-sphinx-dist3") for t in ("drawer", "cup_stack", "can")],
        ),
        Check("SPHINX ≥ DP at the unseen drawer height", [("drawer-sphinx-height", "drawer-dp-height")]),
    ],
    notes="Every column evaluates the same trained models (one per task, method and seed) on the same initial "
    "states; only the evaluation's `eval.perturb` differs (docs/generalization.md).",
)
