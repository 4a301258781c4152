"""``transfer``: a SPHINX waypoint policy trained on one simulator and evaluated on the other.

{SPHINX (xyz + rgb), SPHINX + colour jitter, SPHINX xyz-only} x trained on {PyBullet, ManiSkill}
x evaluated on {PyBullet, ManiSkill} x {Can, Square}. The two backends render the same scene with
different colours (benchmarks/results/transfer_colors.json, docs/transfer.md) and the policy reads
per-point xyz + rgb, so a policy trained on one backend's colours can fail on the other's. The
two fixes:

* colour jitter (``train.data.color_*``, :mod:`sphinx_lab.data.color_aug`): each training sample's
  colours get one random brightness / contrast / saturation / hue draw, with ranges that cover the
  measured gap between the backends in both directions;
* xyz-only point tokens (``train.policy.point_features = "xyz"``): the model never reads colour.

The ``train_on`` modifiers set the cell's ``backend`` (generation and training), so they win over
``python -m ablations.run ... --backend``; ``eval_on`` sets ``eval_backend`` explicitly (a cell
whose two backends agree is the same-backend baseline). Cells that differ only in ``eval_on`` share
one trained model (``CellConfig.model_key``), and cells with the same task and ``train_on`` share
one dataset.
"""

from ablations import CAN, SQUARE, teach_two_seeds
from sphinx_lab.ablation import Ablation, Axis, Bars, Budget, Check, Table, setter

JITTER = {
    "train.data.color_brightness": 0.3,
    "train.data.color_contrast": 0.7,
    "train.data.color_saturation": 0.7,
    "train.data.color_hue": 10.0,
}
"""The colour-jitter strengths of the jitter column, sized from benchmarks/results/transfer_colors.json
(docs/transfer.md): per channel, ManiSkill's body colours are about ``a · PyBullet + b`` with
``a`` 0.61 .. 0.95 and ``b`` 0.17 .. 0.25 (a lower contrast, brighter), the HSV saturation of a
coloured body is 0.58 .. 0.70 times PyBullet's, and the hue differs by at most ~6 degrees; the
ranges below cover these in both directions (contrast 0.3 .. 1.7, saturation 0.3 .. 1.7,
brightness 0.7 .. 1.3, hue ±10 degrees)."""

SPHINX_RGB = setter("sphinx", {"train.policy.method": "sphinx"}, label="SPHINX (xyz + rgb)")
"""SPHINX as trained everywhere else: point tokens read xyz and rgb, no colour augmentation."""
SPHINX_JITTER = setter("sphinx_jitter", {"train.policy.method": "sphinx", **JITTER}, label="SPHINX + colour jitter")
"""SPHINX trained with colour jitter (:data:`JITTER`), one draw per sample."""
SPHINX_XYZ = setter(
    "sphinx_xyz", {"train.policy.method": "sphinx", "train.policy.point_features": "xyz"}, label="SPHINX, xyz only"
)
"""SPHINX whose point tokens read xyz only: colour never reaches the model."""

TRAIN_PYBULLET = setter("pybullet", {"backend": "pybullet"}, label="trained on PyBullet")
"""Generate the demos and train on PyBullet."""
TRAIN_MANISKILL = setter("maniskill", {"backend": "maniskill"}, label="trained on ManiSkill")
"""Generate the demos and train on ManiSkill."""
EVAL_PYBULLET = setter("pybullet", {"eval_backend": "pybullet"}, label="evaluated on PyBullet")
"""Evaluate on PyBullet."""
EVAL_MANISKILL = setter("maniskill", {"eval_backend": "maniskill"}, label="evaluated on ManiSkill")
"""Evaluate on ManiSkill."""

TASKS = ("can", "square")
METHODS = ("sphinx", "sphinx_jitter", "sphinx_xyz")
BACKENDS = ("pybullet", "maniskill")
OTHER = {"pybullet": "maniskill", "maniskill": "pybullet"}


def cell(task: str, method: str, train_on: str, eval_on: str) -> str:
    """The cell name of one grid point (axes: task, method, train_on, eval_on)."""
    return f"{task}-{method}-{train_on}-{eval_on}"


def cross_vs_same(method: str):
    """(cross-backend cell, same-backend cell) pairs of ``method``: per task and training backend."""
    return [(cell(t, method, b, OTHER[b]), cell(t, method, b, b)) for t in TASKS for b in BACKENDS]


def fix_vs_rgb(method: str, at_home: bool = False):
    """(``method`` cell, plain SPHINX cell) pairs evaluated on the other backend, or with
    ``at_home`` on the training backend (what the fix costs where its model was trained): per task
    and training backend."""
    pairs = []
    for t in TASKS:
        for b in BACKENDS:
            ev = b if at_home else OTHER[b]
            pairs.append((cell(t, method, b, ev), cell(t, "sphinx", b, ev)))
    return pairs


SMOKE = Budget(
    "smoke",
    preset="smoke",
    seeds=1,
    eval_episodes=1,
    max_demos=2,
    max_tasks=1,
    overrides={"eval.max_decisions": 3, "eval.max_steps": 40},
    est_gen_s_per_demo=15.0,
    est_train_s=5.0,
    est_eval_s_per_episode=5.0,
)
"""smoke: the plumbing only (Can, 2 demos per backend, the smoke model, one 40-step episode per cell):
a few minutes on 2 CPU cores, ManiSkill's demos and episodes the slowest part."""

TEACH = teach_two_seeds(est_gen_s_per_demo=5.0, est_train_s=1000.0, est_eval_s_per_episode=3.0)
"""teach: 2 seeds x 50 episodes per cell (100 per grid point), the teach model for 140 epochs (as
the shared teach budget); demos and evaluation on ManiSkill cost about 6x PyBullet's per step
(docs/backends.md), hence the cost model's higher per-demo and per-episode seconds."""

ABLATION = Ablation(
    name="transfer",
    description="Cross-simulator transfer: SPHINX (rgb / + colour jitter / xyz-only) trained on PyBullet or "
    "ManiSkill, evaluated on each, on Can and Square",
    axes=[
        Axis("task", [CAN, SQUARE]),
        Axis("method", [SPHINX_RGB, SPHINX_JITTER, SPHINX_XYZ]),
        Axis("train_on", [TRAIN_PYBULLET, TRAIN_MANISKILL]),
        Axis("eval_on", [EVAL_PYBULLET, EVAL_MANISKILL]),
    ],
    base={"train.data.alpha": 0.2},
    table=Table(rows=["method", "train_on"], cols=["task", "eval_on"], title="Cross-simulator transfer"),
    paper={},
    paper_source="the paper trains and evaluates on one simulator (Robomimic / robosuite) and on the real "
    "robot, and has no cross-simulator table, so there are no paper numbers beside these cells.",
    budgets={"smoke": SMOKE, "teach": TEACH},
    bars=Bars(panel="task", x="eval_on", hue="method"),
    checks=[
        Check("plain SPHINX: cross-backend within 15 points of same-backend", cross_vs_same("sphinx"), margin=15.0),
        Check("colour jitter: cross-backend within 15 points of same-backend", cross_vs_same("sphinx_jitter"), margin=15.0),
        Check("xyz-only: cross-backend within 15 points of same-backend", cross_vs_same("sphinx_xyz"), margin=15.0),
        Check("colour jitter ≥ plain SPHINX on the other backend", fix_vs_rgb("sphinx_jitter")),
        Check("xyz-only ≥ plain SPHINX on the other backend", fix_vs_rgb("sphinx_xyz")),
        Check("colour jitter ≥ plain SPHINX on its own training backend", fix_vs_rgb("sphinx_jitter", at_home=True)),
        Check("xyz-only ≥ plain SPHINX on its own training backend", fix_vs_rgb("sphinx_xyz", at_home=True)),
    ],
    notes="The transfer goal is a cross-backend success within 15 points of the same-backend cell with the "
    "same method, task and training backend (e.g. can-sphinx_xyz-maniskill-pybullet against "
    "can-sphinx_xyz-maniskill-maniskill); the first three checks judge it on the point estimates. "
    "The bar plot shows the models trained on ManiSkill (the last train_on value). The train_on axis sets "
    "the generation backend, so --backend has no effect on this ablation.",
)
