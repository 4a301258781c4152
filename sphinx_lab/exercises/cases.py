"""The cases of each exercise check: seeded random inputs plus hand-made edge cases, and how a
student's result is compared with the reference's. :mod:`sphinx_lab.exercises.checks` registers them.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT
from sphinx_lab.exercises.core import Case, _to_numpy, compare_arrays

# ----------------------------------------------------------------------------------------------
# Helpers for building cases
# ----------------------------------------------------------------------------------------------


def _rand_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _quat_about(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _torch():
    import torch

    return torch


def _fixed(**kw) -> Callable[[], Dict[str, Any]]:
    """A ``make`` function returning deep copies of fixed numpy inputs (converted on demand)."""

    def make():
        out = {}
        for k, v in kw.items():
            out[k] = v.copy() if isinstance(v, np.ndarray) else v
        return out

    return make


def _fixed_torch(**kw) -> Callable[[], Dict[str, Any]]:
    """Like :func:`_fixed` but numpy float arrays become float32 torch tensors (ints stay ints)."""

    def make():
        torch = _torch()
        out = {}
        for k, v in kw.items():
            if isinstance(v, np.ndarray):
                out[k] = torch.tensor(v, dtype=torch.float32 if v.dtype.kind == "f" else torch.int64)
            else:
                out[k] = v
        return out

    return make


# ----------------------------------------------------------------------------------------------
# Exercise: one step of the linear waypoint controller
# ----------------------------------------------------------------------------------------------


def _linear_step_cases(rng: np.random.Generator) -> List[Case]:
    cases: List[Case] = []
    for i in range(12):
        p = rng.uniform(-0.4, 0.4, 3)
        tp = p + rng.normal(size=3) * rng.choice([0.005, 0.03, 0.2])
        q = _rand_quat(rng)
        tq = _rand_quat(rng) if i % 3 else q.copy()
        delta = float(rng.uniform(0.005, 0.03))
        max_rot = float(rng.uniform(0.05, 0.3))
        cases.append(
            Case(
                f"random {i}",
                _fixed(p=p, q=q, target_p=tp, target_q=tq, delta=delta, max_rot=max_rot),
                hint="compute s = max(distance / delta, angle / max_rot); if s <= 1 return the target, "
                "else move the fraction 1/s of the way in position AND in rotation",
            )
        )
    p0 = np.array([0.1, -0.05, 0.3])
    q0 = np.array([0.0, 1.0, 0.0, 0.0])  # top-down tool
    qz = lambda a: (lambda r: r / np.linalg.norm(r))(
        np.array(
            [  # noqa: E731  q0 turned by a about world z
                0.0,
                np.cos(a / 2),
                np.sin(a / 2),
                0.0,
            ]
        )
    )
    cases += [
        Case(
            "already at the target",
            _fixed(p=p0, q=q0, target_p=p0.copy(), target_q=q0.copy(), delta=0.01, max_rot=0.1),
            hint="when the pose is already at the target, return the target (and do not divide by zero)",
        ),
        Case(
            "target closer than one step",
            _fixed(p=p0, q=q0, target_p=p0 + [0.003, 0.0, -0.002], target_q=qz(0.03), delta=0.01, max_rot=0.1),
            hint="if the target is within delta and max_rot, jump exactly onto it",
        ),
        Case(
            "exactly one step away",
            _fixed(p=p0, q=q0, target_p=p0 + [0.0, 0.01, 0.0], target_q=q0.copy(), delta=0.01, max_rot=0.1),
            hint="a target exactly delta away is reached in this step (s <= 1 includes s == 1)",
        ),
        Case(
            "translation dominates",
            _fixed(p=p0, q=q0, target_p=p0 + [0.1, 0.0, 0.0], target_q=qz(0.05), delta=0.01, max_rot=0.1),
            hint="10 cm at 1 cm per step: both position and rotation move 1/10 of the way",
        ),
        Case(
            "rotation dominates",
            _fixed(p=p0, q=q0, target_p=p0 + [0.0, 0.0, -0.004], target_q=qz(0.8), delta=0.01, max_rot=0.1),
            hint="0.8 rad at 0.1 rad per step means s = 8: the position must also move only 1/8 of the way "
            "(lock-step), not jump to the target",
        ),
        Case(
            "pure rotation",
            _fixed(p=p0, q=q0, target_p=p0.copy(), target_q=qz(-1.2), delta=0.01, max_rot=0.1),
            hint="rotate by max_rot towards the target with slerp (geometry.quat_slerp)",
        ),
        Case(
            "same rotation, opposite quaternion sign",
            _fixed(p=p0, q=q0, target_p=p0 + [0.05, 0.0, 0.0], target_q=-q0, delta=0.01, max_rot=0.1),
            hint="q and -q are the same rotation: the angle between them is 0 (use geometry.quat_angle)",
        ),
        Case(
            "speed 2 (delta 2 cm, max_rot 0.2)",
            _fixed(p=p0, q=q0, target_p=p0 + [-0.07, 0.03, 0.05], target_q=qz(0.4), delta=0.02, max_rot=0.2),
        ),
    ]
    # consecutive steps of one trajectory: the output of step i is the input of step i+1
    from sphinx_lab.geometry import quat_angle, quat_slerp

    p, q = np.array([-0.1, 0.2, 0.25]), _quat_about([0.3, 1.0, 0.1], 2.5)
    tp, tq = np.array([0.05, -0.1, 0.05]), _quat_about([0.0, 1.0, 0.0], np.pi)
    for j in range(5):
        cases.append(
            Case(f"trajectory step {j}", _fixed(p=p.copy(), q=q.copy(), target_p=tp, target_q=tq, delta=0.01, max_rot=0.1))
        )
        d, ang = np.linalg.norm(tp - p), float(quat_angle(q, tq))
        s = max(d / 0.01, ang / 0.1)
        p, q = p + (tp - p) / s, quat_slerp(q, tq, 1 / s)
    return cases


def _linear_step_compare(expected, actual, inputs) -> Optional[str]:
    if not isinstance(actual, (tuple, list)) or len(actual) != 2:
        return "expected a pair (new_p (3,), new_q (4,) wxyz)"
    prob = compare_arrays(expected[0], actual[0], atol=1e-7, rtol=1e-6, what="the position")
    if prob:
        return prob
    qe, qa = _to_numpy(expected[1]), _to_numpy(actual[1])
    if qa is None or qa.shape != (4,):
        return f"the quaternion has shape {None if qa is None else qa.shape}, expected (4,)"
    if abs(np.linalg.norm(qa) - 1.0) > 1e-6:
        return f"the quaternion is not unit length (norm {np.linalg.norm(qa):.6f})"
    err = min(np.abs(qa - qe).max(), np.abs(qa + qe).max())  # q and -q are the same rotation
    if err > 1e-6:
        return f"the rotation differs from the reference (largest quaternion component error {err:.3g}, compared up to sign)"
    return None


# ----------------------------------------------------------------------------------------------
# Exercise: the soft salient target
# ----------------------------------------------------------------------------------------------


def _cloud(rng, B, N, scale=0.15):
    return rng.uniform(-scale, scale, size=(B, N, 3)) + np.array([0.0, 0.0, scale])


def _soft_salient_cases(rng: np.random.Generator) -> List[Case]:
    cases: List[Case] = []
    for i in range(6):
        B, N = int(rng.integers(1, 4)), int(rng.integers(32, 200))
        xyz = _cloud(rng, B, N)
        pick = rng.integers(0, N, size=B)
        click = xyz[np.arange(B), pick] + rng.normal(scale=0.004, size=(B, 3)) * (i % 2)
        r = float(rng.choice([0.03, 0.05, 0.08]))
        cases.append(
            Case(
                f"random {i} (B={B}, N={N}, r={r})",
                _fixed_torch(xyz=xyz, click=click, radius=r),
                hint="weight (r - d) for points with distance d <= r, 0 elsewhere, then divide by the "
                "sum over the points of each cloud (each row sums to 1)",
            )
        )
    # hand-made clouds
    base = np.array([[[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.2], [0.3, 0.3, 0.3]]])
    cases += [
        Case(
            "click exactly on a point",
            _fixed_torch(xyz=base, click=base[:, 0].copy(), radius=0.05),
            hint="the clicked point is the closest: it gets the LARGEST probability (weight r - 0 = r). "
            "The paper's eq. 1 reads `p_i proportional to d`, but its text (and the authors' code) "
            "make the probability DECREASE with distance: use (r - d).",
        ),
        Case(
            "only one point inside the radius",
            _fixed_torch(xyz=base, click=np.array([[0.3, 0.3, 0.29]]), radius=0.05),
            hint="one point within r: it gets probability 1, all others 0",
        ),
        Case("radius covers every point", _fixed_torch(xyz=base, click=np.array([[0.1, 0.1, 0.1]]), radius=1.0)),
        Case(
            "points at and beyond the radius",
            _fixed_torch(
                xyz=np.array([[[0.0, 0.0, 0.0], [0.025, 0.0, 0.0], [0.0, 0.0625, 0.0], [0.0, 0.0, -0.2]]]),
                click=np.array([[0.0, 0.0, 0.0]]),
                radius=0.0625,
            ),
            hint="a point at distance d >= r has weight r - d <= 0 and must get probability 0 (not negative)",
        ),
        Case(
            "two clouds in one batch, different clicks",
            _fixed_torch(
                xyz=np.concatenate([base, base[:, ::-1] * 0.5], 0),
                click=np.array([[0.0, 0.0, 0.0], [0.15, 0.15, 0.15]]),
                radius=0.05,
            ),
            hint="normalise each cloud (row) on its own: sum over the points axis (dim=-1), not the whole batch",
        ),
        Case(
            "no point inside the radius",
            _fixed_torch(xyz=base, click=np.array([[0.6, 0.6, 0.6]]), radius=0.05),
            hint="when no point lies within r (a click off the sampled cloud), fall back to a one-hot target "
            "on the NEAREST point, so the sample still has a salient label",
        ),
        Case("duplicated points", _fixed_torch(xyz=np.repeat(base[:, :3], 2, axis=1), click=base[:, 1].copy(), radius=0.05)),
        Case(
            "mixed batch: one cloud with no point inside the radius, one with",
            _fixed_torch(xyz=np.concatenate([base, base], 0), click=np.array([[0.6, 0.6, 0.6], [0.0, 0.0, 0.0]]), radius=0.05),
            hint="decide the nearest-point fallback PER CLOUD (row), e.g. with torch.where on a (B,) mask; "
            "a test on the whole batch (`if w.sum() == 0`) leaves the empty row as 0 / 0 = NaN",
        ),
        Case(
            "mixed batch: empty rows first and last",
            _fixed_torch(
                xyz=np.concatenate([base, base, base[:, ::-1]], 0),
                click=np.array([[0.6, 0.6, 0.6], [0.005, 0.0, 0.0], [-0.5, 0.2, 0.1]]),
                radius=0.05,
            ),
            hint="every cloud gets its own fallback: only the rows with no point within r become one-hot",
        ),
    ]
    return cases


def _soft_target(xyz, click, radius):
    """(B,N,3), (B,3) numpy -> (B,N): the library's soft salient map (the one numpy implementation)."""
    from sphinx_lab.data.waypoint_dataset import soft_salient_target_np

    return soft_salient_target_np(xyz, click, radius)


def _torch_soft_target(soft_salient_target_np: Callable) -> Callable:
    """The library's numpy soft target in the exercise's contract: torch (B,N,3), (B,3) -> (B,N)."""

    def soft_salient_target(xyz, click, radius: float = 0.05):
        torch = _torch()
        p = soft_salient_target_np(xyz.detach().cpu().numpy(), click.detach().cpu().numpy(), float(radius))
        return torch.from_numpy(p).to(device=xyz.device)

    return soft_salient_target


def _soft_salient_compare(expected, actual, inputs) -> Optional[str]:
    prob = compare_arrays(expected, actual, atol=1e-5, rtol=1e-4, what="the target map")
    if prob:
        return prob
    return None


# ----------------------------------------------------------------------------------------------
# Exercise: the masked offset loss (the paper's eq. 3)
# ----------------------------------------------------------------------------------------------


def _offset_cases(rng: np.random.Generator) -> List[Case]:
    cases: List[Case] = []
    for i in range(6):
        B, N = int(rng.integers(1, 5)), int(rng.integers(16, 128))
        xyz = _cloud(rng, B, N)
        wp = xyz[np.arange(B), rng.integers(0, N, size=B)] + rng.normal(scale=0.05, size=(B, 3))
        target = _soft_target(xyz, xyz[np.arange(B), rng.integers(0, N, size=B)], float(rng.choice([0.05, 0.1])))
        pred = (xyz - wp[:, None]) + rng.normal(scale=0.02, size=(B, N, 3))
        cases.append(
            Case(
                f"random {i} (B={B}, N={N})",
                _fixed_torch(pred_offset=pred, xyz=xyz, waypoint_pos=wp, target=target),
                hint="per cloud: squared error summed over xyz, averaged over the points whose target > 0; "
                "then the mean over the batch. The offset target is xyz - waypoint_pos.",
            )
        )
    xyz = np.array([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]]])
    wp = np.array([[0.0, 0.0, 0.2]])
    tgt = np.array([[0.7, 0.3, 0.0, 0.0]])
    cases += [
        Case(
            "perfect prediction: loss 0",
            _fixed_torch(pred_offset=xyz - wp[:, None], xyz=xyz, waypoint_pos=wp, target=tgt),
            hint="offset target = point - waypoint (the waypoint is read out as point - offset)",
        ),
        Case(
            "zero prediction, two salient points",
            _fixed_torch(pred_offset=np.zeros_like(xyz), xyz=xyz, waypoint_pos=wp, target=tgt),
            hint="eq. 3 averages the masked errors with EQUAL weight 1/#(p_i > 0); it does not weight them by p_i",
        ),
        Case(
            "errors on non-salient points are ignored",
            _fixed_torch(
                pred_offset=(xyz - wp[:, None])
                + np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [5.0, 0.0, 0.0]]]),
                xyz=xyz,
                waypoint_pos=wp,
                target=tgt,
            ),
            hint="points whose target p_i is 0 are masked out of the loss",
        ),
        Case(
            "one salient point",
            _fixed_torch(pred_offset=np.full_like(xyz, 0.05), xyz=xyz, waypoint_pos=wp, target=np.array([[0.0, 0.0, 1.0, 0.0]])),
        ),
        Case(
            "batch with different numbers of salient points",
            _fixed_torch(
                pred_offset=np.zeros((2, 4, 3)),
                xyz=np.concatenate([xyz, xyz * 2], 0),
                waypoint_pos=np.array([[0.0, 0.0, 0.2], [0.1, 0.0, 0.0]]),
                target=np.array([[0.25, 0.25, 0.25, 0.25], [0.0, 1.0, 0.0, 0.0]]),
            ),
            hint="average within each cloud first (over its own salient points), then over the batch",
        ),
        Case(
            "a cloud with no salient point (empty mask): loss 0",
            _fixed_torch(pred_offset=np.full_like(xyz, 0.3), xyz=xyz, waypoint_pos=wp, target=np.zeros((1, 4))),
            hint="with no point whose target is > 0 the cloud contributes 0, not 0 / 0 = NaN: divide by "
            "the count clamped to at least 1 (e.g. mask.sum(-1).clamp(min=1))",
        ),
        Case(
            "batch with one empty-mask cloud",
            _fixed_torch(
                pred_offset=np.full((2, 4, 3), 0.1),
                xyz=np.concatenate([xyz, xyz * 2], 0),
                waypoint_pos=np.array([[0.0, 0.0, 0.2], [0.1, 0.0, 0.0]]),
                target=np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.6, 0.4, 0.0]]),
            ),
            hint="an empty cloud contributes 0 and still counts in the batch mean; the other cloud's loss is "
            "averaged over its own salient points. No NaN, and no NaN gradient.",
        ),
        Case(
            "tiny but positive labels count as salient",
            _fixed_torch(
                pred_offset=np.zeros((2, 4, 3)),
                xyz=np.concatenate([xyz, xyz * 3], 0),
                waypoint_pos=np.array([[0.0, 0.0, 0.2], [0.2, 0.0, 0.0]]),
                target=np.array([[0.9989, 1e-3, 1e-4, 0.0], [2e-7, 0.0, 0.5, 0.4999998]]),
            ),
            hint="the mask is target > 0 exactly: a label of 1e-4 or 1e-7 is salient (no threshold like > 1e-3)",
        ),
    ]
    return cases


def _eq3_reference(offset_loss: Callable) -> Callable:
    """The library's ``offset_loss`` defaults to the authors' soft-label weighting; the exercise
    teaches the paper's eq. 3, an equal-weight mean over the points with ``p_i > 0``."""

    def eq3(pred_offset, xyz, waypoint_pos, target):
        return offset_loss(pred_offset, xyz, waypoint_pos, target, weighting="mask")

    return eq3


def _scalar_compare(expected, actual, inputs) -> Optional[str]:
    a = _to_numpy(actual)
    if a is None:
        return "the loss is None (did you forget to `return` it?)"
    if a.shape not in ((), (1,)):
        return f"the loss must be a scalar (one number for the batch), got shape {tuple(a.shape)}"
    if not hasattr(actual, "requires_grad"):
        return "the loss must be a torch tensor (so that it can be back-propagated), got " + type(actual).__name__
    return compare_arrays(np.reshape(_to_numpy(expected), ()), np.reshape(a, ()), atol=1e-6, rtol=1e-4, what="the loss")


def _offset_grad_extra(student, ref, case: Case) -> Optional[str]:
    """The loss must carry the right gradient to ``pred_offset`` (no detach, no numpy detour)."""
    grads = []
    for fn in (ref, student):
        kw = case.make()
        kw["pred_offset"].requires_grad_(True)
        out = fn(**kw)
        if not getattr(out, "requires_grad", False):
            return "the loss carries no gradient to pred_offset (was something detached or converted to numpy?)"
        out.backward()
        grads.append(kw["pred_offset"].grad)
    return compare_arrays(grads[0], grads[1], atol=1e-6, rtol=1e-4, what="d loss / d pred_offset")


# ----------------------------------------------------------------------------------------------
# Exercise: the top-k waypoint read-out
# ----------------------------------------------------------------------------------------------


def _topk_cases(rng: np.random.Generator) -> List[Case]:
    cases: List[Case] = []
    for i in range(6):
        N = int(rng.integers(8, 150))
        k = int(rng.integers(1, min(N, 10) + 1))
        xyz = _cloud(rng, 1, N)[0]  # (N, 3)
        logits = rng.normal(size=N) * 3  # (N,)
        offsets = rng.normal(scale=0.05, size=(N, 3))  # (N, 3)
        cases.append(
            Case(
                f"random {i} (N={N}, k={k})",
                _fixed_torch(xyz=xyz, logits=logits, offsets=offsets, k=k),
                hint="take the k points with the HIGHEST logits, form xyz - offset for each, average them",
            )
        )
    xyz = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
    off = np.array([[0.0, 0.0, -0.1], [0.1, 0.0, -0.1], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    cases += [
        Case(
            "k = 1 is the argmax",
            _fixed_torch(xyz=xyz, logits=np.array([0.0, 5.0, 1.0, -1.0]), offsets=off, k=1),
            hint="the waypoint is point - offset (offset = point - waypoint), here (0.1,0,0) - (0.1,0,-0.1)",
        ),
        Case("k = N averages every point", _fixed_torch(xyz=xyz, logits=np.array([0.0, 5.0, 1.0, -1.0]), offsets=off, k=4)),
        Case(
            "k larger than N is clipped to N",
            _fixed_torch(xyz=xyz, logits=np.array([0.0, 5.0, 1.0, -1.0]), offsets=off, k=9),
            hint="with fewer than k points, use all of them (k = min(k, N))",
        ),
        Case(
            "negative logits",
            _fixed_torch(xyz=xyz, logits=np.array([-9.0, -1.0, -2.0, -30.0]), offsets=off, k=2),
            hint="rank by the logit value, largest first (not by its absolute value)",
        ),
        Case("the paper's 3 points", _fixed_torch(xyz=xyz + 0.5, logits=np.array([3.0, 0.0, 2.0, 9.0]), offsets=-off, k=3)),
    ]
    return cases


def _topk_compare(expected, actual, inputs) -> Optional[str]:
    return compare_arrays(expected, actual, atol=1e-6, rtol=1e-5, what="the waypoint position")


# ----------------------------------------------------------------------------------------------
# Exercise: temporal-augmentation index selection
# ----------------------------------------------------------------------------------------------


def make_episode_layout(segments: Sequence[tuple]) -> Dict[str, np.ndarray]:
    """Per-step ``mode``, ``segment_start``, ``segment_len`` of an episode built from
    ``segments = [("waypoint", k), ("dense", L), ...]``; a final terminate step is appended.

    >>> make_episode_layout([("waypoint", 3), ("dense", 2)])["mode"]
    array([0, 0, 0, 1, 1, 2], dtype=uint8)
    """
    modes, starts, lens = [], [], []
    t = 0
    for kind, n in segments:
        m = {"waypoint": MODE_WAYPOINT, "dense": MODE_DENSE}[kind]
        modes += [m] * n
        starts += [t] * n
        lens += [n] * n
        t += n
    modes.append(MODE_TERMINATE)
    starts.append(t)
    lens.append(1)
    return {
        "mode": np.array(modes, np.uint8),
        "segment_start": np.array(starts, np.int32),
        "segment_len": np.array(lens, np.int32),
    }


def _ta_cases(rng: np.random.Generator) -> List[Case]:
    cases: List[Case] = []
    alphas = [0.0, 0.1, 0.2, 0.25, 0.5, 0.75, 1.0]
    for i in range(8):
        segs = []
        for _ in range(int(rng.integers(2, 7))):
            segs.append(("waypoint" if rng.random() < 0.75 else "dense", int(rng.integers(1, 40))))
        lay = make_episode_layout(segs)
        a = float(rng.choice(alphas))
        if _ta_ambiguous(lay, a):
            continue
        cases.append(
            Case(
                f"random {i} (alpha={a}, segments {segs})",
                _fixed(alpha=a, **lay),
                hint="keep waypoint-mode steps t with (t - segment_start[t]) <= alpha * segment_len[t]",
            )
        )
    lay = make_episode_layout([("waypoint", 10), ("waypoint", 8), ("dense", 5), ("waypoint", 4)])
    cases += [
        Case(
            "alpha = 0: only the first step of each waypoint segment",
            _fixed(alpha=0.0, **lay),
            hint="alpha = 0 means no augmentation: only t = t' (the step the waypoint was given)",
        ),
        Case(
            "alpha = 0.25 hits a step exactly (8 * 0.25 = 2)",
            _fixed(alpha=0.25, **lay),
            hint="the bound is inclusive: t <= t' + alpha * k (t - t' = 2 is kept when alpha * k = 2)",
        ),
        Case(
            "alpha = 1: every waypoint step, no dense or terminate step",
            _fixed(alpha=1.0, **lay),
            hint="dense (mode 1) and terminate (mode 2) steps have no waypoint label: never select them",
        ),
        Case("alpha = 0.5", _fixed(alpha=0.5, **lay)),
        Case("one-step segments", _fixed(alpha=0.5, **make_episode_layout([("waypoint", 1), ("waypoint", 1), ("dense", 1)]))),
        Case(
            "dense only",
            _fixed(alpha=0.2, **make_episode_layout([("dense", 6)])),
            hint="no waypoint steps: return an empty index array",
        ),
    ]
    return cases


def _ta_ambiguous(lay: Dict[str, np.ndarray], alpha: float) -> bool:
    """True if ``(t-t')/k <= alpha`` and ``t-t' <= alpha*k`` disagree somewhere (float rounding)."""
    t = np.arange(len(lay["mode"]))
    rel = (t - lay["segment_start"]).astype(np.float64)
    k = lay["segment_len"].astype(np.float64)
    return bool(((rel / k <= alpha) != (rel <= alpha * k)).any())


def _ta_compare(expected, actual, inputs) -> Optional[str]:
    if actual is None:
        return "the result is None (did you forget to `return` it?)"
    a = _to_numpy(actual)
    e = _to_numpy(expected).astype(np.int64)
    if a.dtype == bool:
        return "return the selected step INDICES (e.g. np.nonzero(mask)[0]), not a boolean mask"
    if a.ndim != 1:
        return f"expected a 1-D array of step indices, got shape {tuple(a.shape)}"
    if a.dtype.kind == "f":
        if not np.all(a == np.round(a)):
            return "the indices are not integers"
    a = a.astype(np.int64)
    if len(a) and not np.all(np.diff(a) > 0):
        return "the indices must be sorted in increasing order without repeats"
    missing, extra = np.setdiff1d(e, a), np.setdiff1d(a, e)
    if len(missing) or len(extra):
        mode = inputs["mode"]
        desc = []
        if len(missing):
            desc.append(f"missing steps {missing[:10].tolist()}" + (" ..." if len(missing) > 10 else ""))
        if len(extra):
            desc.append(
                f"extra steps {extra[:10].tolist()} (their modes: {mode[extra[:10]].tolist()})"
                + (" ..." if len(extra) > 10 else "")
            )
        return "; ".join(desc)
    return None
