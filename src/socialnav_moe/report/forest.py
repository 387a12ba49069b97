"""The claims as a forest plot: one row per comparison "A vs B" of :mod:`claims`, our paired
difference A - B with its 95 % interval, SMS and exact-action accuracy side by side.

The paper's claimed direction (A better: a positive difference) is the shaded side of each
panel; the paper's own SMS difference, from its tables, is a hollow diamond. A comparison
without a paired difference (an outside model, runs without per-scene scores) has no point and
says why in its label.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

from socialnav_moe.report.claims import AGREES, DISAGREES, ClaimResult, comparison_name, paper_difference
from socialnav_moe.report.figures import save_figure

COLOURS = {AGREES: "#1a7f37", DISAGREES: "#cf222e"}
GREY = "#6e7781"
PANELS = (("sms", "SMS"), ("action", "exact-action accuracy"))
LABEL_CHARS = 64


def forest_rows(results: Sequence[ClaimResult]) -> list[dict]:
    """Each comparison's label, verdict, paired differences (metric -> (diff, lo, hi) or None)
    and the paper's SMS difference."""
    rows = []
    for res in results:
        for o in res.outcomes:
            paired = o.paired or {}
            diffs = {m: None if paired.get(m) is None else (paired[m].diff, paired[m].lo, paired[m].hi)
                     for m, _ in PANELS}
            label = textwrap.shorten(f"{res.id}: {comparison_name(o)}", LABEL_CHARS, placeholder="...")
            if not o.paired:
                label += " (not paired)"
            rows.append({"label": label, "verdict": o.verdict, "diffs": diffs, "paper": paper_difference(o)})
    return rows


def forest_figure(path: Path, results: Sequence[ClaimResult]) -> None:
    """Write the forest plot of ``results`` to ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    rows = forest_rows(results)
    fig, axes = plt.subplots(1, 2, figsize=(12, 1.4 + 0.3 * max(len(rows), 1)), sharey=True)
    ys = list(range(len(rows)))[::-1]
    for ax, (metric, title) in zip(axes, PANELS):
        values = [abs(v) for r in rows if r["diffs"][metric] for v in r["diffs"][metric] if v is not None]
        values += [abs(r["paper"]) for r in rows if metric == "sms" and r["paper"] is not None]
        span = max(values + [0.05]) * 1.15
        ax.axvspan(0, span, color="#ddf4ff", zorder=0)
        ax.axvline(0, color="black", lw=0.8)
        for y, r in zip(ys, rows):
            d = r["diffs"][metric]
            colour = COLOURS.get(r["verdict"], GREY)
            if d is not None:
                diff, lo, hi = d
                if lo is not None:
                    ax.plot([lo, hi], [y, y], color=colour, lw=2)
                ax.plot([diff], [y], "o", color=colour, ms=5)
            if metric == "sms" and r["paper"] is not None:
                ax.plot([r["paper"]], [y], "D", mfc="none", mec="black", ms=6)
        ax.set_xlim(-span, span)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("ours A - B, 95% paired interval (shaded: A better, the paper's claim)", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[0].set_yticks(ys, [r["label"] for r in rows], fontsize=7)
    axes[0].set_ylim(-0.8, len(rows) - 0.2)
    handles = [plt.Line2D([], [], color=c, marker="o", lw=2, label=v) for v, c in
               ((AGREES, COLOURS[AGREES]), (DISAGREES, COLOURS[DISAGREES]), ("inconclusive", GREY))]
    handles.append(plt.Line2D([], [], ls="none", marker="D", mfc="none", mec="black", label="the paper's SMS A - B"))
    fig.legend(handles=handles, loc="upper center", ncol=4, fontsize=8, frameon=False, bbox_to_anchor=(0.5, 1.0))
    save_figure(fig, path)
