"""Check (or re-sync) the ``.ipynb`` pair of every notebook in ``notebooks/``.

The notebooks' source is the jupytext percent script ``notebooks/NN_name.py``. Each has a paired
``notebooks/NN_name.ipynb``, committed **without outputs**, so plain Jupyter, VS Code and Colab open
it too. A pair is in sync when the ``.ipynb`` has the same cells (type and source, in order) as the
``.py``. Its metadata pairs it back (``jupytext.formats = "ipynb,py:percent"``), so saving the
``.ipynb`` in a Jupyter with jupytext (``make lab``) rewrites the ``.py`` as well.

    python scripts/check_notebooks.py          # exit 0, or exit 1 with the list of problems
    python scripts/check_notebooks.py --sync   # (re)write every .ipynb from its .py, outputs dropped

``make notebooks-sync`` runs the second one. The check also runs in the test suite
(``tests/test_notebook_pairs.py``).
"""

from __future__ import annotations

import argparse
import difflib
import hashlib
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
PAIR_FORMATS = "ipynb,py:percent"
SYNC_COMMAND = "make notebooks-sync  (or: .venv/bin/python scripts/check_notebooks.py --sync)"


def notebook_sources(nb_dir: Path = NB_DIR) -> list[Path]:
    """The notebooks' percent scripts: ``NN_name.py`` in ``nb_dir``."""
    return sorted(nb_dir.glob("[0-9][0-9]_*.py"))


_HEADER_FORMATS = re.compile(r"^(#\s+formats:\s*)(\S.*?)\s*$", re.MULTILINE)


def _header(text: str) -> tuple[int, int] | None:
    """The span of the jupytext YAML header (``# ---`` ... ``# ---``) at the top of a percent script."""
    m = re.match(r"(?:#!.*\n)?(?:#.*coding[:=].*\n)?# ---\n(?:#.*\n)*?# ---\n", text)
    return (m.start(), m.end()) if m else None


def pair_header(py: Path) -> bool:
    """Make the ``.py``'s jupytext header pair it with its ``.ipynb`` (``formats: ipynb,py:percent``).

    jupytext reads a notebook's pairing from the ``.py`` header: with ``formats: py:percent`` a
    JupyterLab that opens the ``.ipynb`` can neither save it nor keep the ``.py`` up to date. Only that
    one header line changes. Returns whether the file was rewritten.
    """
    text = py.read_text(encoding="utf-8")
    span = _header(text)
    if span is None:
        raise ValueError(f"{py.name}: no jupytext header (# --- ... # ---) to record the pairing in")
    head = text[span[0] : span[1]]
    m = _HEADER_FORMATS.search(head)
    if m is None:
        raise ValueError(f"{py.name}: its jupytext header has no 'formats:' line; add '#     formats: {PAIR_FORMATS}'")
    if m.group(2).strip("'\"") == PAIR_FORMATS:
        return False
    head = head[: m.start(2)] + PAIR_FORMATS + head[m.end(2) :]
    py.write_text(text[: span[0]] + head + text[span[1] :], encoding="utf-8")
    return True


def _cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source) for c in nb.cells]


def _cell_id(py: Path, index: int, source: str, taken: set[str]) -> str:
    digest = hashlib.sha1(f"{py.name}:{index}:{source}".encode()).hexdigest()
    for n in range(8, len(digest) + 1):  # deterministic, unique within the notebook
        if digest[:n] not in taken:
            return digest[:n]
    return f"{digest[:8]}-{index}"


def expected_notebook(py: Path, previous=None):
    """The ``.ipynb`` notebook for ``py``: its cells without outputs, paired back to the ``.py``.

    Cell ids are kept from ``previous`` (the current ``.ipynb``) for unchanged cells, so a re-sync
    only touches what changed; new cells get ids derived from their position and source.
    """
    import jupytext

    nb = jupytext.read(py, fmt="py:percent")
    meta = dict(nb.metadata.get("jupytext", {}))
    meta.pop("text_representation", None)
    meta["formats"] = PAIR_FORMATS
    nb.metadata["jupytext"] = meta
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    taken: set[str] = set()
    if previous is not None:
        old, new = _cells(previous), _cells(nb)
        matcher = difflib.SequenceMatcher(a=old, b=new, autojunk=False)
        for block in matcher.get_matching_blocks():
            for k in range(block.size):
                cid = previous.cells[block.a + k].get("id")
                if cid and cid not in taken:
                    nb.cells[block.b + k]["id"] = cid
                    taken.add(cid)
    for i, cell in enumerate(nb.cells):
        if cell.get("id") not in taken:
            cell["id"] = _cell_id(py, i, cell.source, taken)
            taken.add(cell["id"])
    return nb


def _read_ipynb(path: Path):
    import nbformat

    return nbformat.read(path, as_version=4)


def _outputs(nb) -> list[int]:
    """Indices of the code cells that carry outputs or an execution count."""
    return [
        i for i, c in enumerate(nb.cells) if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count") is not None)
    ]


def _first_difference(a: list[tuple[str, str]], b: list[tuple[str, str]]) -> str:
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            what = "cell type" if x[0] != y[0] else "source"
            return f"cell {i} differs ({what}): .py {x[1][:60]!r} vs .ipynb {y[1][:60]!r}"
    return f"the .py has {len(a)} cells, the .ipynb {len(b)}"


def check(nb_dir: Path = NB_DIR) -> list[str]:
    """Every problem with the notebook pairs in ``nb_dir``, one line each (empty: all good)."""
    import jupytext

    problems: list[str] = []
    sources = notebook_sources(nb_dir)
    if not sources:
        return [f"{nb_dir}: no notebooks (NN_name.py) found"]
    stems = {p.stem for p in sources}
    for py in sources:
        ipynb = py.with_suffix(".ipynb")
        rel = f"{nb_dir.name}/{ipynb.name}"
        if not ipynb.exists():
            problems.append(f"{rel}: missing (the pair of {py.name})")
            continue
        try:
            nb = _read_ipynb(ipynb)
        except Exception as err:
            problems.append(f"{rel}: unreadable ({type(err).__name__}: {err})")
            continue
        with_outputs = _outputs(nb)
        if with_outputs:
            problems.append(f"{rel}: committed with outputs or execution counts (code cells {with_outputs})")
        want, got = _cells(jupytext.read(py, fmt="py:percent")), _cells(nb)
        if want != got:
            problems.append(f"{rel}: out of sync with {py.name}: {_first_difference(want, got)}")
        formats = jupytext.read(py, fmt="py:percent").metadata.get("jupytext", {}).get("formats")
        if formats != PAIR_FORMATS:
            problems.append(f"{nb_dir.name}/{py.name}: its jupytext header says formats: {formats}, not {PAIR_FORMATS}")
        if "kernelspec" not in nb.metadata:
            problems.append(f"{rel}: no kernelspec in its metadata")
    for ipynb in sorted(nb_dir.glob("*.ipynb")):
        if ipynb.stem not in stems:
            problems.append(f"{nb_dir.name}/{ipynb.name}: no {ipynb.stem}.py next to it (the .py is the source)")
    return problems


class NewerNotebookError(RuntimeError):
    """An ``.ipynb`` was edited after its ``.py``: re-syncing from the ``.py`` would lose those edits."""


def sync(nb_dir: Path = NB_DIR, force: bool = False) -> list[Path]:
    """(Re)write every ``.ipynb`` from its ``.py``, without outputs; returns the files that changed.

    It first makes each ``.py`` header pair it with its ``.ipynb`` (:func:`pair_header`, one line).

    An ``.ipynb`` whose cells differ from its ``.py`` and that is newer than it (edited in VS Code or
    Colab, say) is not overwritten unless ``force``: :class:`NewerNotebookError` names those files.
    """
    import nbformat

    newer, plan = [], []
    for py in notebook_sources(nb_dir):
        ipynb = py.with_suffix(".ipynb")
        previous = None
        if ipynb.exists():
            try:
                previous = _read_ipynb(ipynb)
            except Exception:
                previous = None
        nb = expected_notebook(py, previous)
        if (
            previous is not None
            and not force
            and _cells(previous) != _cells(nb)
            and ipynb.stat().st_mtime > py.stat().st_mtime + 1.0
        ):
            newer.append(ipynb)
        plan.append((ipynb, nbformat.writes(nb, version=4) + "\n"))
    if newer:
        names = ", ".join(f"{nb_dir.name}/{p.name}" for p in newer)
        fix = " ; ".join(f".venv/bin/jupytext --to py:percent {nb_dir.name}/{p.name}" for p in newer)
        raise NewerNotebookError(
            f"{names}: edited after the .py, and the cells differ; a sync from the .py would lose those edits. "
            f"To keep them, write them into the .py first ({fix}), then sync again; "
            f"to drop them, sync with --force (make notebooks-sync FORCE=1)."
        )
    changed = [py for py in notebook_sources(nb_dir) if pair_header(py)]
    for ipynb, text in plan:
        if not ipynb.exists() or ipynb.read_text(encoding="utf-8") != text:
            ipynb.write_text(text, encoding="utf-8")
            changed.append(ipynb)
        # Not newer than its .py: jupytext (make lab) then reads the cells from the .py, where a newer
        # .ipynb makes it compare the two texts, and the .py header (`formats: py:percent`) differs.
        py_stat = ipynb.with_suffix(".py").stat()
        if ipynb.stat().st_mtime_ns > py_stat.st_mtime_ns:
            os.utime(ipynb, ns=(py_stat.st_atime_ns, py_stat.st_mtime_ns))
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sync", action="store_true", help="(re)write every .ipynb from its .py, then check")
    ap.add_argument("--force", action="store_true", help="with --sync: overwrite an .ipynb even if it is newer than its .py")
    ap.add_argument("--dir", type=Path, default=NB_DIR, help="the notebooks folder (default: notebooks/)")
    args = ap.parse_args(argv)
    if args.sync:
        try:
            written = sync(args.dir, force=args.force)
        except NewerNotebookError as err:
            print(f"[notebooks] error: {err}", file=sys.stderr)
            return 1
        for path in written:
            print(f"[notebooks] wrote {args.dir.name}/{path.name}")
    problems = check(args.dir)
    if problems:
        print(f"[notebooks] {len(problems)} problem(s) with the .py/.ipynb pairs:", file=sys.stderr)
        for line in problems:
            print(f"  - {line}", file=sys.stderr)
        print(f"Fix: {SYNC_COMMAND}", file=sys.stderr)
        return 1
    print(f"[notebooks] {len(notebook_sources(args.dir))} pairs in sync, no outputs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
