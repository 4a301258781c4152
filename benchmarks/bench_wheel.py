"""The wheel, built and installed in a clean venv: does the installed package run on its own?

    .venv/bin/python benchmarks/bench_wheel.py            # writes benchmarks/results/wheel.json

Offline by design (no package index is reached):

1. copy the working tree's files (tracked and untracked-not-ignored, from ``git ls-files``) to a
   temporary folder, so the build writes no ``build/``, ``dist/`` or ``*.egg-info`` in the repository;
2. ``python -m build --wheel --no-isolation`` there (the installed setuptools and wheel; without the
   ``build`` package, ``pip wheel --no-deps --no-build-isolation``);
3. check the wheel's contents: ``sphinx_lab/tasks/*.py`` (the top-level ``tasks/`` folder, installed
   as ``sphinx_lab.tasks``), no top-level ``tasks``/``ablations``/``exercises``/``notebooks``, the
   version in its METADATA equal to ``sphinx_lab.__version__``, the ``sphinx-lab`` console script;
4. a clean venv (``python -m venv``, no system site-packages) that stands for "a machine that
   already has torch": a ``.pth`` file puts a folder of links to this venv's installed
   distributions on its path (torch, numpy, ManiSkill, pip ...), *all but sphinx-lab itself* (so
   neither the editable install nor the repository is visible), and the wheel is installed with
   ``pip install --no-deps --no-index``;
   ``pip check`` then says whether every requirement of the wheel is met by what is there;
5. from a folder outside the repository: ``sphinx-lab doctor --no-probe``, and
   ``from sphinx_lab import tasks; tasks.names()`` with ``sphinx_lab.__file__`` inside the clean venv.

Not what this does: resolve the dependencies from PyPI (``pip install sphinx_lab-*.whl`` on a
machine that has torch does that; see README "Installing from a wheel").
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "wheel.json"
TOP_LEVEL_FORBIDDEN = ("tasks/", "ablations/", "exercises/", "notebooks/", "tests/", "benchmarks/")


def run(cmd, cwd=None, env=None, timeout=600):
    t0 = time.time()
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    return r, time.time() - t0


def copy_tree(dst: Path) -> int:
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT, capture_output=True, check=True
    ).stdout.split(b"\0")
    n = 0
    for f in files:
        if not f:
            continue
        src = ROOT / f.decode()
        if not src.is_file():  # deleted in the working tree
            continue
        d = dst / f.decode()
        d.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, d)
        n += 1
    return n


def build_wheel(src: Path, dist: Path):
    try:
        import build  # noqa: F401

        cmd = [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", dist, src]
    except ImportError:
        cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", dist, src]
    r, dt = run(cmd, cwd=src)
    wheels = sorted(dist.glob("sphinx_lab-*.whl"))
    return cmd, r, dt, wheels


def inspect_wheel(whl: Path, version: str):
    names = zipfile.ZipFile(whl).namelist()
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    meta_txt = zipfile.ZipFile(whl).read(meta).decode()
    ep = next((n for n in names if n.endswith(".dist-info/entry_points.txt")), None)
    ep_txt = zipfile.ZipFile(whl).read(ep).decode() if ep else ""
    tasks_py = sorted(n for n in names if n.startswith("sphinx_lab/tasks/") and n.endswith(".py"))
    repo_tasks = sorted(p.name for p in (ROOT / "tasks").glob("*.py"))
    meta_version = next((ln.split(":", 1)[1].strip() for ln in meta_txt.splitlines() if ln.startswith("Version:")), "")
    return {
        "files": len(names),
        "size_kb": round(whl.stat().st_size / 1024, 1),
        "tasks_py": [n.rsplit("/", 1)[1] for n in tasks_py],
        "tasks_complete": [n.rsplit("/", 1)[1] for n in tasks_py] == repo_tasks,
        "forbidden_top_level": sorted({n.split("/")[0] for n in names if n.startswith(TOP_LEVEL_FORBIDDEN)}),
        "metadata_version": meta_version,
        "version_matches": meta_version == version,
        "console_script": "sphinx-lab = sphinx_lab.cli:main" in ep_txt,
    }


def site_packages(python: str) -> Path:
    out = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], capture_output=True, text=True
    )
    return Path(out.stdout.strip())


def link_farm(src_site: Path, dst: Path) -> int:
    """Links to every entry of ``src_site`` except sphinx-lab's own (its dist-info, editable finder
    and .pth files): the dependencies, as on a machine that has them but not this package."""
    dst.mkdir(parents=True)
    n = 0
    for p in src_site.iterdir():
        low = p.name.lower()
        if low.startswith(("sphinx_lab", "sphinx-lab", "__editable__", "__pycache__")) or low.endswith(".pth"):
            continue
        (dst / p.name).symlink_to(p)
        n += 1
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (printed)")
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from sphinx_lab import __version__

    tmp = Path(tempfile.mkdtemp(prefix="sphinx_wheel_"))
    res = {"version": __version__, "python": sys.version.split()[0], "date": time.strftime("%Y-%m-%d"), "steps": {}}
    ok = True
    t_all = time.time()
    try:
        src, dist = tmp / "src", tmp / "dist"
        res["steps"]["copy"] = {"files": copy_tree(src)}
        cmd, r, dt, wheels = build_wheel(src, dist)
        res["steps"]["build"] = {"cmd": " ".join(map(str, cmd[1:])), "s": round(dt, 1), "rc": r.returncode}
        if r.returncode != 0 or len(wheels) != 1:
            res["steps"]["build"]["tail"] = (r.stdout + r.stderr)[-3000:]
            raise RuntimeError("the build failed")
        whl = wheels[0]
        res["wheel"] = whl.name
        res["contents"] = inspect_wheel(whl, __version__)
        c = res["contents"]
        ok &= c["tasks_complete"] and not c["forbidden_top_level"] and c["version_matches"] and c["console_script"]

        venv = tmp / "venv"
        # no pip of its own: the linked pip (and setuptools) of the dependencies, so `pip check` sees one
        # set of them; pip installs into the interpreter that runs it, i.e. the clean venv
        r, dt = run([sys.executable, "-m", "venv", "--without-pip", venv])
        vpy = str(venv / "bin" / "python")
        vsite = site_packages(vpy)
        farm = tmp / "deps"
        n = link_farm(site_packages(sys.executable), farm)
        (vsite / "_machine_has_torch.pth").write_text(str(farm) + "\n")
        res["steps"]["venv"] = {"s": round(dt, 1), "rc": r.returncode, "dependency_links": n}
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
        env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
        r, dt = run([vpy, "-m", "pip", "install", "--no-deps", "--no-index", whl], env=env)
        res["steps"]["install"] = {"cmd": "pip install --no-deps --no-index " + whl.name, "s": round(dt, 1), "rc": r.returncode}
        if r.returncode != 0:
            res["steps"]["install"]["tail"] = (r.stdout + r.stderr)[-3000:]
            raise RuntimeError("the install failed")
        r, dt = run([vpy, "-m", "pip", "check"], env=env)
        res["steps"]["pip_check"] = {"rc": r.returncode, "out": (r.stdout + r.stderr).strip()[-2000:]}
        ok &= r.returncode == 0

        away = tmp / "elsewhere"
        away.mkdir()
        r, dt = run([venv / "bin" / "sphinx-lab", "doctor", "--no-probe"], cwd=away, env=env)
        res["steps"]["doctor"] = {"s": round(dt, 1), "rc": r.returncode, "out": r.stdout.strip()[-2000:]}
        if r.returncode != 0:
            res["steps"]["doctor"]["err"] = r.stderr[-2000:]
        ok &= r.returncode == 0
        probe = (
            "import json, importlib.util, sphinx_lab; from sphinx_lab import tasks; "
            "print(json.dumps({'file': sphinx_lab.__file__, 'version': sphinx_lab.__version__, 'names': tasks.names(), "
            "'top_level_tasks': importlib.util.find_spec('tasks') is not None, "
            "'ablations': importlib.util.find_spec('ablations') is not None}))"
        )
        r, dt = run([vpy, "-c", probe], cwd=away, env=env)
        imp = {"s": round(dt, 1), "rc": r.returncode}
        if r.returncode == 0:
            imp.update(json.loads(r.stdout.strip().splitlines()[-1]))
            imp["from_clean_venv"] = str(imp["file"]).startswith(str(venv))
            ok &= imp["from_clean_venv"] and bool(imp["names"]) and not imp["top_level_tasks"] and not imp["ablations"]
        else:
            imp["err"] = r.stderr[-2000:]
            ok = False
        res["steps"]["import_tasks"] = imp
    except Exception as e:  # noqa: BLE001 - recorded in the result
        res["error"] = f"{type(e).__name__}: {e}"
        ok = False
    finally:
        res["total_s"] = round(time.time() - t_all, 1)
        res["ok"] = bool(ok)
        if a.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    from sphinx_lab import io

    io.write_json(a.out, res)
    print(json.dumps(res, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
