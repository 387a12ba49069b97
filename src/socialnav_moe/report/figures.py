"""The paper's figures, reproduced (matplotlib, Agg, PNG; each written atomically).

* :func:`outputs_figure`: test images with the action as an arrow from the robot (bottom
  centre): annotated blue, ours red, other models yellow / green / ...; the arrow's angle is
  the direction, its length the speed; a stop is a horizontal bar; an answer we cannot parse
  is a "?".
* :func:`rft_figure`: with vs without RFT: metric bars with 95 % intervals, the reward before
  and after RFT (``rft.json``), and example answers.
* :func:`failures_figure`: the test images where our action is farthest from the annotated
  one, each marked acceptable or not (the scene model's acceptable actions).
* :func:`routing_figure`: share of tokens per expert for each dialogue turn kind.
* :func:`curves_figure`: training loss per stage (from MLflow).
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from socialnav_moe import imaging
from socialnav_moe.data.scene_model import DIRECTIONS
from socialnav_moe.evaluate.actions import parse_action
from socialnav_moe.evaluate.scene_scores import truth_action
from socialnav_moe.io import atomic_path
from socialnav_moe.report.stats import Summary

ANNOTATED, OURS = "annotated", "ours"
PALETTE = {ANNOTATED: "#1f5fd6", OURS: "#d62728", "GPT-4o": "#f2c200", "Claude": "#2ca02c",
           "with RFT": "#d62728", "without RFT": "#f2c200"}
_MORE = ("#9467bd", "#8c564b", "#e377c2", "#17becf")
ANGLES = {"move forward": 0.0, "slight left": -25.0, "slight right": 25.0, "turn left": -60.0, "turn right": 60.0}
LENGTHS = {"slow": 0.22, "moderate": 0.34, "fast": 0.46}
_ORDER = {"turn left": -2, "slight left": -1, "move forward": 0, "slight right": 1, "turn right": 2}
_SPEED = {"slow": 0, "moderate": 1, "fast": 2}
SHORT = {"sms": "SMS", "sbert_cos": "SBERT", "bertscore_f1": "BS-F1", "action_accuracy": "action",
         "acceptable_rate": "acceptable"}

Action = tuple  # (direction | None, speed | None)


def colour(name: str, index: int = 0) -> str:
    return PALETTE.get(name, _MORE[index % len(_MORE)])


@dataclasses.dataclass
class Sample:
    """One test image with the annotated action and each model's action answer."""

    id: str
    image: Path
    truth: Action
    acceptable: list[Action]
    answers: dict[str, str]  # model name -> action answer text

    def action(self, name: str) -> Action:
        return tuple(parse_action(self.answers[name]))

    def is_acceptable(self, name: str) -> bool:
        return self.action(name) in self.acceptable


def samples(predictions: Mapping[str, Sequence[dict]], test: Mapping[str, dict], images: Path) -> list[Sample]:
    """Join each model's predictions (name -> rows) with the test records, by id, in the
    first model's order; ids missing from any model are left out, and so are records whose
    annotated action names no direction. The annotated action is evaluation's
    (:func:`~socialnav_moe.evaluate.scene_scores.truth_action`): ``meta.action``, else the
    parsed reference answer (real SNEI carries no ``meta.action``)."""
    by_model = {m: {r["id"]: r for r in rows} for m, rows in predictions.items()}
    first = next(iter(predictions.values()), [])
    out = []
    for row in first:
        rec = test.get(row["id"])
        if rec is None or not all(row["id"] in rows for rows in by_model.values()):
            continue
        truth = truth_action({"meta": rec.get("meta"), "reference": row["reference"]})
        if truth[0] is None:
            continue
        out.append(Sample(row["id"], images / row.get("image", rec["image"]), truth,
                          [tuple(a) for a in rec.get("meta", {}).get("acceptable", [])],
                          {m: rows[row["id"]]["prediction"] for m, rows in by_model.items()}))
    return out


def pick_diverse(items: Sequence[Sample], n: int) -> list[Sample]:
    """Up to ``n`` samples, one per annotated direction in turn (deterministic: file order)."""
    queues = {d: [s for s in items if s.truth[0] == d] for d in DIRECTIONS}
    picked: list[Sample] = []
    while len(picked) < n and any(queues.values()):
        for d in DIRECTIONS:
            if queues[d] and len(picked) < n:
                picked.append(queues[d].pop(0))
    return picked


def action_distance(pred: Action, truth: Action) -> float:
    """How far a predicted action is from the annotated one: steps between directions (stop
    vs moving: 3), plus half the speed steps; an unparsed direction counts 5."""
    (dp, sp), (dt, st) = pred, truth
    if dp is None:
        return 5.0
    if (dp == "stop") != (dt == "stop"):
        dd = 3.0
    else:
        dd = 0.0 if dp == "stop" else float(abs(_ORDER[dp] - _ORDER[dt]))
    ds = 1.0 if sp is None or st is None else float(abs(_SPEED[sp] - _SPEED[st]))
    return dd + 0.5 * ds


def failure_cases(items: Sequence[Sample], n: int, model: str = OURS) -> list[Sample]:
    """The ``n`` samples whose ``model`` action is farthest from the annotation (ties: by id)."""
    scored = [(action_distance(s.action(model), s.truth), s) for s in items]
    scored = [x for x in scored if x[0] > 0]
    scored.sort(key=lambda x: (-x[0], x[1].id))
    return [s for _, s in scored[:n]]


def routing_shares(rows: Sequence[dict]) -> tuple[list[str], np.ndarray]:
    """Turn kinds (in order of appearance) and the mean share of tokens per expert for each."""
    sums: dict[str, list[np.ndarray]] = {}
    for row in rows:
        for kind, shares in (row.get("routing") or {}).items():
            sums.setdefault(kind, []).append(np.asarray(shares, dtype=float))
    kinds = list(sums)
    if not kinds:
        return [], np.zeros((0, 0))
    width = max(len(v) for vs in sums.values() for v in vs)
    mat = np.stack([np.mean([np.pad(v, (0, width - len(v))) for v in sums[k]], axis=0) for k in kinds])
    return kinds, mat


# ----------------------------------------------------------------------------- drawing
def save_figure(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _image(path: Path) -> np.ndarray:
    return np.asarray(imaging.open_rgb(path))


def draw_action(ax, action: Action, color: str, width: int, height: int, offset: float = 0.0) -> None:
    """The action as an arrow from the bottom centre (``offset``: shift, a fraction of the width)."""
    from matplotlib import patheffects

    direction, speed = action
    x0, y0 = width * (0.5 + offset), height * 0.96
    if direction is None:
        ax.text(x0, y0 - 0.15 * height, "?", color=color, fontsize=14, ha="center", weight="bold")
        return
    if direction == "stop":
        y = y0 - 0.06 * height - offset * height
        ax.plot([x0 - 0.16 * width, x0 + 0.16 * width], [y, y], color=color, lw=4, solid_capstyle="butt",
                path_effects=[patheffects.Stroke(linewidth=6, foreground="white"), patheffects.Normal()])
        return
    length = LENGTHS.get(speed, LENGTHS["moderate"]) * height
    a = math.radians(ANGLES[direction])
    arrow = ax.annotate("", xy=(x0 + length * math.sin(a), y0 - length * math.cos(a)), xytext=(x0, y0),
                        arrowprops=dict(arrowstyle="-|>", color=color, lw=2.4, mutation_scale=14,
                                        linestyle="-" if speed else "--"))
    arrow.arrow_patch.set_path_effects([patheffects.Stroke(linewidth=4.2, foreground="white"), patheffects.Normal()])


def _panel(ax, s: Sample, models: Sequence[str], title: str = "") -> None:
    img = _image(s.image)
    h, w = img.shape[:2]
    ax.imshow(img, interpolation="nearest")
    names = [ANNOTATED, *models]
    for i, name in enumerate(names):
        act = s.truth if name == ANNOTATED else s.action(name)
        draw_action(ax, act, colour(name, i), w, h, offset=0.05 * (i - (len(names) - 1) / 2))
    ax.set_title(title or s.id, fontsize=8)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_axis_off()


def _fmt_action(a: Action) -> str:
    return f"{a[0] or '?'}, {a[1] or '?'}"


def _legend(fig, names: Sequence[str]) -> None:
    from matplotlib.lines import Line2D
    handles = [Line2D([0], [0], color=colour(n, i), lw=3) for i, n in enumerate([ANNOTATED, *names])]
    fig.legend(handles, [ANNOTATED, *names], loc="lower center", ncol=len(names) + 1, fontsize=8, frameon=False)


def _answers_text(s: Sample, models: Sequence[str], width: int = 34) -> str:
    lines = [f"annotated: {_fmt_action(s.truth)}"]
    for m in models:
        lines += textwrap.wrap(f"{m} [{_fmt_action(s.action(m))}]: {s.answers[m]}", width)[:4]
    return "\n".join(lines)


def outputs_figure(path: Path, items: Sequence[Sample], models: Sequence[str], n: int = 6) -> Path:
    import matplotlib.pyplot as plt
    picks = pick_diverse(items, n)
    cols = max(1, min(3, len(picks)))
    rows = max(1, math.ceil(len(picks) / cols))
    fig, axes = plt.subplots(2 * rows, cols, figsize=(3.3 * cols, 4.3 * rows), squeeze=False,
                             gridspec_kw={"height_ratios": [1, 0.42] * rows, "hspace": 0.08})
    for k, ax in enumerate(axes[0::2].flat):
        ax_t = axes[1::2].flat[k]
        ax_t.set_axis_off()
        if k >= len(picks):
            ax.set_axis_off()
            continue
        _panel(ax, picks[k], models)
        ax_t.text(0, 1, _answers_text(picks[k], models), va="top", fontsize=6, family="monospace")
    _legend(fig, models)
    fig.suptitle("Model outputs on test images (arrow: direction; length: speed; bar: stop)", fontsize=10)
    return save_figure(fig, path)


def _bars(ax, groups: Mapping[str, Mapping[str, Summary | None]], title: str) -> None:
    """Grouped bars: one group per metric, one bar per series, 95 % interval as error bars."""
    series = list(groups)
    metrics = list(dict.fromkeys(m for g in groups.values() for m in g))
    x = np.arange(len(metrics))
    width = 0.8 / max(1, len(series))
    for i, name in enumerate(series):
        vals = [groups[name].get(m) for m in metrics]
        means = [v.mean if v else np.nan for v in vals]
        err = [v.half if v is not None and v.has_ci else 0.0 for v in vals]
        ax.bar(x + (i - (len(series) - 1) / 2) * width, means, width, yerr=err, capsize=3,
               color=colour(name, i), label=name)
    ax.set_xticks(x, [SHORT.get(m, m) for m in metrics], fontsize=7)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)


def rft_figure(path: Path, bars: Mapping[str, Mapping[str, Summary | None]],
               rewards: Mapping[str, Mapping[str, Summary | None]] | None, examples: Sequence[Sample],
               labels: Sequence[str] = ("with RFT", "without RFT")) -> Path:
    import matplotlib.pyplot as plt
    ncol = max(2, len(examples))
    fig = plt.figure(figsize=(3.6 * ncol, 8.2))
    grid = fig.add_gridspec(3, ncol, height_ratios=[1, 1, 0.5], hspace=0.3)
    _bars(fig.add_subplot(grid[0, : ncol // 2 if rewards else ncol]), bars,
          "test metrics (mean, 95% CI over seeds)")
    if rewards:
        _bars(fig.add_subplot(grid[0, ncol // 2:]), rewards, "RFT reward on training prompts (greedy)")
    for k, s in enumerate(examples):
        _panel(fig.add_subplot(grid[1, k]), s, labels, s.id)
        ax_t = fig.add_subplot(grid[2, k])
        ax_t.set_axis_off()
        ax_t.text(0, 1, _answers_text(s, labels, 40), va="top", fontsize=6, family="monospace")
    _legend(fig, labels)
    fig.suptitle("With vs without RFT (examples: the first test images where the two actions differ)",
                 fontsize=10)
    return save_figure(fig, path)


def failures_figure(path: Path, cases: Sequence[Sample], model: str = OURS) -> Path:
    import matplotlib.pyplot as plt
    n = max(1, len(cases))
    fig, axes = plt.subplots(2, n, figsize=(3.4 * n, 5.4), squeeze=False, gridspec_kw={"height_ratios": [1, 0.6]})
    for k in range(n):
        axes[1, k].set_axis_off()
        if k >= len(cases):
            axes[0, k].set_axis_off()
            axes[0, k].text(0.5, 0.5, "no disagreement with the annotation", ha="center", fontsize=8)
            continue
        s = cases[k]
        verdict = "acceptable" if s.is_acceptable(model) else "NOT acceptable"
        _panel(axes[0, k], s, [model], f"{s.id}: ours {verdict}")
        ok = ", ".join(f"({d}, {v})" for d, v in s.acceptable)
        axes[1, k].text(0, 1, _answers_text(s, [model], 38) + "\n" + "\n".join(textwrap.wrap("acceptable: " + ok, 38)),
                        va="top", fontsize=6, family="monospace")
    _legend(fig, [model])
    fig.suptitle("Failure cases: where our action is farthest from the annotated one", fontsize=10)
    return save_figure(fig, path)


def routing_figure(path: Path, kinds: Sequence[str], shares: np.ndarray, title: str) -> Path:
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    if not len(kinds):
        ax.text(0.5, 0.5, "no routing recorded in predictions.jsonl", ha="center", va="center")
        ax.set_axis_off()
    else:
        n_exp = shares.shape[1]
        x = np.arange(len(kinds))
        width = 0.8 / n_exp
        for e in range(n_exp):
            ax.bar(x + (e - (n_exp - 1) / 2) * width, shares[:, e], width, label=f"expert {e}", color=_MORE[e % 4])
        ax.axhline(1.0 / n_exp, color="grey", ls="--", lw=1, label="uniform")
        ax.set_xticks(x, kinds, fontsize=8)
        ax.set_ylabel("share of tokens")
        ax.set_ylim(0, 1.25 * max(float(shares.max()), 1.0 / n_exp))
        ax.legend(fontsize=7, ncol=n_exp + 1, loc="upper center")
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path)


def curves_figure(path: Path, curves: Mapping[str, Mapping[str, Sequence[tuple[int, float]]]],
                  note: str = "") -> Path:
    """One panel per stage and metric, one line per seed: ``curves["<stage> <metric>"][seed] =
    [(step, value), ...]``."""
    import matplotlib.pyplot as plt
    stages = [s for s in curves if curves[s]]
    n = max(1, len(stages))
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 2.9), squeeze=False)
    if not stages:
        axes[0, 0].text(0.5, 0.5, "no training curves: " + (note or "none found"), ha="center", va="center",
                        fontsize=8, wrap=True)
        axes[0, 0].set_axis_off()
    for ax, stage in zip(axes[0], stages):
        for i, (seed, points) in enumerate(sorted(curves[stage].items())):
            steps, values = zip(*points) if points else ((), ())
            ax.plot(steps, values, lw=1.2, label=f"seed {seed}", color=_MORE[i % 4])
        ax.set_title(stage, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.set_ylabel(stage.rsplit(" ", 1)[-1], fontsize=8)
        ax.legend(fontsize=6)
    fig.suptitle("Training curves per stage (final recipe, from MLflow)" + (f": {note}" if note and stages else ""),
                 fontsize=10, y=1.04)
    return save_figure(fig, path)
