"""The ablation plots: grouped bars and a curve over a numeric config field (PNG, written atomically).

Both read :class:`~sphinx_lab.ablation.results.CellResult` s; the report calls them, never the reverse.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from sphinx_lab import io
from sphinx_lab.ablation.grid import CELL_JOIN, Ablation
from sphinx_lab.ablation.results import CellResult, axis_label
from sphinx_lab.config import get_field


def save_fig(fig, path: Path) -> None:
    """Save a matplotlib figure as PNG, atomically."""
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")


def plot_bars(ablation: Ablation, out: Path, results: Dict[str, CellResult]) -> Optional[Path]:
    """Grouped bars (mean ± std over seeds; a one-seed bar: its Wilson 95 % interval) per panel,
    paper numbers as black diamonds."""
    if ablation.bars is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [a.name for a in ablation.axes]
    pax, xax, hax = ablation.bars.panel, ablation.bars.x, ablation.bars.hue
    others = [a for a in names if a not in (pax, xax, hax)]
    pmods = ablation.axis(pax).modifiers if pax is not None else [None]
    xmods = ablation.axis(xax).modifiers
    hmods = ablation.axis(hax).modifiers
    fixed = {a: ablation.axis(a).modifiers[-1].name for a in others}  # other axes: last value
    fig, axs = plt.subplots(1, len(pmods), figsize=(4.2 * len(pmods), 3.6), squeeze=False, sharey=True)
    width = 0.8 / len(hmods)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for pi, pm in enumerate(pmods):
        ax = axs[0, pi]
        for hi, hm in enumerate(hmods):
            for xi, xm in enumerate(xmods):
                d = {xax: xm.name, hax: hm.name, **fixed}
                if pm is not None:
                    d[pax] = pm.name
                r = results[CELL_JOIN.join(d[n] for n in names)]
                x = xi + (hi - (len(hmods) - 1) / 2) * width
                if r.rates:
                    ax.bar(
                        x,
                        r.mean,
                        width * 0.95,
                        yerr=[[r.error_bar[0]], [r.error_bar[1]]],
                        capsize=3,
                        color=colors[hi % len(colors)],
                        label=hm.label if xi == 0 else None,
                    )
                else:
                    ax.text(
                        x,
                        2,
                        "not run" if r.status == "not run" else "no data",
                        rotation=90,
                        ha="center",
                        va="bottom",
                        fontsize=7,
                        color="gray",
                    )
                    if xi == 0:
                        ax.bar(x, 0, width, color=colors[hi % len(colors)], label=hm.label)
                if r.paper is not None:
                    ax.plot(
                        [x],
                        [r.paper],
                        marker="D",
                        color="black",
                        markersize=4,
                        label="paper" if (pi == 0 and hi == 0 and xi == 0) else None,
                        linestyle="none",
                    )
        ax.set_xticks(range(len(xmods)))
        ax.set_xticklabels([m.label for m in xmods], rotation=15, fontsize=8)
        if pm is not None:
            ax.set_title(axis_label(ablation, pax, pm.name, results), fontsize=9)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
        if pi == 0:
            ax.set_ylabel("success rate (%)")
    handles, labels = [], []
    for ax in axs[0]:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in labels:
                handles.append(h)
                labels.append(l)
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), fontsize=8, bbox_to_anchor=(0.5, 1.08))
    extra = (" (" + ", ".join(f"{a}={ablation.axis(a).get(v).label}" for a, v in fixed.items()) + ")") if fixed else ""
    fig.suptitle(f"{ablation.name}: mean ± std over seeds (one seed: Wilson 95 %){extra}", y=1.14, fontsize=10)
    path = out / "bars.png"
    save_fig(fig, path)
    plt.close(fig)
    return path


def plot_curve(ablation: Ablation, out: Path, results: Dict[str, CellResult]) -> Optional[Path]:
    """Success vs a numeric config field (the α curve), one line per value of the line axis."""
    if ablation.curve is None:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [a.name for a in ablation.axes]
    curve = ablation.curve
    xax, xfield, lax = curve.x, curve.field, curve.lines
    others = [a for a in names if a not in (xax, lax)]
    fig, ax = plt.subplots(figsize=(5.2, 3.6))
    for other_combo in itertools.product(*[ablation.axis(a).modifiers for a in others]) if others else [()]:
        for lm in ablation.axis(lax).modifiers:
            xs, ys, es = [], [], []
            for xm in ablation.axis(xax).modifiers:
                if curve.only is not None and xm.name not in curve.only:
                    continue
                d = {xax: xm.name, lax: lm.name, **{a: m.name for a, m in zip(others, other_combo)}}
                r = results[CELL_JOIN.join(d[n] for n in names)]
                if r.rates:
                    xs.append(float(get_field(ablation.probe([xm]), xfield)))
                    ys.append(r.mean)
                    es.append(r.error_bar)
            if xs:
                lab = " · ".join([axis_label(ablation, lax, lm.name, results)] + [m.label for m in other_combo])
                ax.errorbar(xs, ys, yerr=np.array(es).T, marker="o", capsize=3, label=lab)  # (2, points): below, above
    if curve.mark is not None:
        ax.axvline(curve.mark, color="gray", linestyle=":", linewidth=1)
    ax.set_xlabel(curve.label or xfield)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    if len(ax.get_legend_handles_labels()[0]) > 4:  # many lines: the legend beside the axes, where it hides no point
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=8)
    ax.set_title(
        f"{ablation.name}: success vs {curve.label or xfield}\n(mean ± std over seeds; one seed: Wilson 95 %)", fontsize=9
    )
    path = out / f"{xax}_curve.png"
    save_fig(fig, path)
    plt.close(fig)
    return path
