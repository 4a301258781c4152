"""Small helpers shared by test modules (import as ``from helpers import ...``; pytest puts tests/ on sys.path).

The injected ablation steps are top-level functions, so a spawn process pool or a Ray worker can
import them (both get the driver's sys.path)."""

import json
import os
from pathlib import Path


class Lazy(dict):
    """A dict that builds missing entries on first use (so ``-k drawer`` builds only the drawer's simulator)."""

    def __init__(self, make):
        super().__init__()
        self.make = make

    def __missing__(self, key):
        self[key] = v = self.make(key)
        return v


def fake_dataset(request, path, workers):
    """Writes a small file at ``path`` and counts its calls in ``<datasets>/calls.txt``."""
    Path(path).write_text(json.dumps(request))
    with open(Path(path).parent / "calls.txt", "a") as f:
        f.write(Path(path).name + "\n")
    return {"episodes": request["demos"]}


def fake_cell(cfg, cell_dir, dataset):
    """A deterministic 'evaluation': success depends on the method, alpha and seed. Appends one line
    ``<pid> <torch threads>`` per run to ``<cell>/runs.txt`` (a run counter that names the process)."""
    import torch

    from sphinx_lab import ablation as ab

    assert Path(dataset).exists(), "the cell ran before its dataset existed"
    with open(Path(cell_dir) / "runs.txt", "a") as f:
        f.write(f"{os.getpid()} {torch.get_num_threads()}\n")
    n = cfg.eval.episodes
    base = {"vanilla": 0.2, "vanilla_auxsp": 0.5, "sphinx": 0.7}[cfg.method] + cfg.alpha + 0.05 * cfg.seed
    k = min(n, int(round(base * n)))
    return ab.normalise_eval({"episodes": [{"success": i < k} for i in range(n)]}, train_s=1.0, eval_s=0.5 * n)


def failing_cell(cfg, cell_dir, dataset):
    """Like :func:`fake_cell`, but the ``vanilla`` / alpha 0 cell raises."""
    if cfg.method == "vanilla" and cfg.alpha == 0.0:
        raise RuntimeError("boom on purpose")
    return fake_cell(cfg, cell_dir, dataset)


def slow_train(cfg):
    """A 'training' that takes a second and counts itself in ``<out>/../../../../trained.txt`` (the
    sweep folder), for the shared-model concurrency test (importable by a spawned worker)."""
    import time

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    time.sleep(1.0)
    (out / "ckpt.pt").write_text("weights")
    with open(out.parents[3] / "trained.txt", "a") as f:
        f.write(f"{out}\n")
    with open(out.parents[3] / "trained_at.txt", "a") as f:  # when the training ended (seconds since the epoch)
        f.write(f"{time.time()}\n")
    return {"ckpt": str(out / "ckpt.pt"), "steps": 1}


def quick_eval(ecfg):
    return {"episodes": [{"success": True}] * ecfg.episodes}


def fixed_fingerprint(task):
    """A task fingerprint that needs no task module imported (the dataset keys of a unit-test plan)."""
    return "fixed-fingerprint"


def plan_sweep(root, name="temporal_aug", budget="smoke", **kw):
    """The plan of ablation ``name`` at ``budget`` into ``root/out``, datasets in ``root/datasets``."""
    import ablations
    from sphinx_lab import ablation as ab

    abl = ablations.get(name)
    return ab.make_plan(abl, abl.budget(budget), root / "out", root / "datasets", fingerprint=fixed_fingerprint, **kw)
