"""The paper's claims (``paper_results.yaml`` ``claims:``) checked against the reproduction.

Each claim is a fixed list of comparisons "row A beats row B" in one table (:data:`RULES`,
written from the paper's text, not from our results). The verdict uses **SMS**, the paper's
headline metric (Sec. IV-B: "the following text compares the results of SMS"):

* where both rows carry per-scene scores (metrics.json ``per_record``: the same test scenes and
  seeds), the comparison is **paired**: the mean difference A - B with its 95 % interval, the
  paired bootstrap over scenes within seeds (:func:`~socialnav_moe.report.stats.paired_bootstrap`)
  widened by training variance (:func:`~socialnav_moe.report.stats.with_training_variance`:
  ``var = v_scenes + 2 s^2 / n_seeds``, ``s`` the between-seed SD of a model's mean score pooled
  over the recipes run with at least :data:`REPLICATE_SEEDS` seeds; without such replicates the
  interval is the scenes' alone and says so); it **agrees** when the interval lies above 0,
  **disagrees** when below, else it is **inconclusive**; a decided comparison whose interval
  excludes the paper's own difference says whether ours is smaller or larger. The paired
  difference of exact-action accuracy is shown beside it. **Stability**: where the two rows share
  at least two seeds, the same comparison is made on two disjoint halves of them (alternate
  seeds); it is stable when neither half decides otherwise than the other;
* otherwise (an outside model, or runs without per-scene scores) a comparison **agrees** when
  both rows have a 95 % interval (two or more seeds) and the intervals are disjoint with A above
  B; it **disagrees** when they are disjoint with A below B; otherwise it is **inconclusive**
  (the intervals overlap, a single seed, or a row not run);
* a claim disagrees if any of its comparisons disagrees, agrees if all agree, else it is
  inconclusive.

The claims table has one short row per comparison: the paper's own numbers (and its relative
gain, computed from its tables), our paired differences of SMS and of exact-action accuracy, and
the verdicts; :mod:`socialnav_moe.report.forest` draws the same differences as a forest plot.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Mapping, Sequence

from socialnav_moe.report.formats import Grid
from socialnav_moe.report.stats import (
    Paired,
    Summary,
    TrainingVariance,
    overlap,
    paired_bootstrap,
    seed_means,
    training_variance,
    with_training_variance,
)
from socialnav_moe.report.tables import MAIN_METRIC, Row, Table

AGREES, DISAGREES, INCONCLUSIVE = "agrees", "disagrees", "inconclusive"
REPLICATE_SEEDS = 5   # a recipe run with this many seeds gives the training variance


@dataclasses.dataclass(frozen=True)
class Comparison:
    table: str
    high: dict  # selector of the row the claim says is better
    low: dict


def _c(table: str, pairs: Sequence[tuple[dict, dict]]) -> tuple[Comparison, ...]:
    return tuple(Comparison(table, h, lo) for h, lo in pairs)


_GSPO, _NONE = "gspo-ssr", "none"
RULES: dict[str, tuple[Comparison, ...]] = {
    "augmented_beats_original": _c("table2_accuracy", [({"dataset": "augmented"}, {"dataset": "original"})]),
    "phi_best_slm": _c("table3_slm", [({"slm": "phi"}, {"slm": "qwen"}), ({"slm": "phi"}, {"slm": "stablelm"})]),
    "experts_scale_top1": _c("table4_topk", [({"experts": e + 1, "top_k": 1}, {"experts": e, "top_k": 1})
                                             for e in (1, 2, 3)]),
    "top1_beats_topk": _c("table4_topk", [({"experts": 4, "top_k": 1}, {"experts": 4, "top_k": 2})]),
    "siglip_beats_clip": _c("table5_vision", [({"vision": "siglip"}, {"vision": "clip"})]),
    "frozen_beats_trained": _c("table6_vision_training", [({"vision_frozen": True}, {"vision_frozen": False})]),
    "gspo_grpo_dpo": _c("table7_rft", [({"rft": _GSPO}, {"rft": "grpo-ssr"}), ({"rft": "grpo-ssr"}, {"rft": "dpo"})]),
    "ssr_beats_hard_char": _c("table8_reward", [({"rft": _GSPO}, {"rft": "gspo-hard"}),
                                                ({"rft": _GSPO}, {"rft": "gspo-char"})]),
    "multi_beats_single": _c("table9_turns", [({"rft": _NONE, "turns": "multi"}, {"rft": _NONE, "turns": "single"}),
                                              ({"rft": _GSPO, "turns": "multi"}, {"rft": _GSPO, "turns": "single"})]),
    "rft_helps": _c("table9_turns", [({"rft": _GSPO, "turns": "multi"}, {"rft": _NONE, "turns": "multi"})]),
    "beats_large_vlms": _c("table2_accuracy", [({"dataset": "augmented"}, {"model": "GPT-4o"}),
                                               ({"dataset": "augmented"}, {"model": "Claude"})]),
}


def compare(high: Summary | None, low: Summary | None) -> str:
    """Verdict of "high beats low" from two across-seed summaries (see the module docstring)."""
    if high is None or low is None or not (high.has_ci and low.has_ci) or overlap(high, low):
        return INCONCLUSIVE
    return AGREES if high.mean > low.mean else DISAGREES


def compare_paired(p: Paired | None) -> str:
    """Verdict of "high beats low" from the paired difference high - low."""
    if p is None or p.lo is None:
        return INCONCLUSIVE
    return AGREES if p.lo > 0 else DISAGREES if p.hi < 0 else INCONCLUSIVE


def combine(verdicts: Sequence[str]) -> str:
    if not verdicts:
        return INCONCLUSIVE
    if DISAGREES in verdicts:
        return DISAGREES
    return AGREES if all(v == AGREES for v in verdicts) else INCONCLUSIVE


@dataclasses.dataclass
class Outcome:
    """One comparison: the two rows, the paper's and our main-metric values, the verdict."""

    comparison: Comparison
    high: Row | None
    low: Row | None
    verdict: str
    why: str = ""
    paired: dict[str, Paired | None] | None = None  # metric -> high - low on the same scenes
    halves: tuple[str, str] | None = None  # the verdicts on two disjoint halves of the seeds
    effect: str = ""   # "smaller than the paper's" / "larger than the paper's" (decided, interval excludes it)

    @property
    def stable(self) -> bool | None:
        """The two seed halves give the same verdict: a half that decides where the other does not,
        or decides the other way, is unstable (None: fewer than two shared seeds)."""
        return None if self.halves is None else self.halves[0] == self.halves[1]

@dataclasses.dataclass
class ClaimResult:
    id: str
    text: str
    quoted: str | None
    table: str
    outcomes: list[Outcome]

    @property
    def verdict(self) -> str:
        return combine([o.verdict for o in self.outcomes])


def _reason(high: Row | None, low: Row | None, metric: str) -> str:
    for row in (high, low):
        if row is None:
            return "row not in the table"
        if row.ours.get(metric) is None:
            return f"{_name(row)}: no reproduced result"
    h, lo = high.ours[metric], low.ours[metric]
    if not (h.has_ci and lo.has_ci):
        return "one seed: no confidence interval"
    return "95% intervals overlap" if overlap(h, lo) else ""


Scenes = Callable[[object, str], "dict[int, dict[str, float | None]] | None"]
PAIRED_METRICS = ("sms", "action")  # per-scene keys of metrics.json per_record


Variance = Mapping[str, TrainingVariance]   # metric -> the training variance of a model's mean


def replicate_variance(scenes: Scenes, recipes, extra: Sequence[Callable] = (),
                       min_seeds: int = REPLICATE_SEEDS) -> dict[str, TrainingVariance]:
    """Per paired metric, the training variance pooled over the ``recipes`` (and the ``extra``
    models: ``metric -> {seed: {scene: value}}``, e.g. the final recipe's SFT stage) run with at
    least ``min_seeds`` seeds (metrics without such replicates are left out)."""
    out = {}
    for m in PAIRED_METRICS:
        scores = [scenes(r, m) for r in recipes] + [f(m) for f in extra]
        groups = [seed_means(s) for s in scores if s]
        tv = training_variance(groups, min_seeds)
        if tv is not None:
            out[m] = tv
    return out


def _paired(high: Row | None, low: Row | None, scenes: Scenes | None, tv: Variance | None = None,
            seeds: set[int] | None = None) -> dict[str, Paired | None] | None:
    """The paired differences high - low of :data:`PAIRED_METRICS`, where both rows are runs of
    ours with per-scene scores (on ``seeds`` only, where given), widened by ``tv``."""
    if scenes is None or high is None or low is None or high.recipe is None or low.recipe is None:
        return None
    out = {}
    for m in PAIRED_METRICS:
        a, b = scenes(high.recipe, m), scenes(low.recipe, m)
        if a is None or b is None:
            return None
        if seeds is not None:
            a, b = ({s: v for s, v in x.items() if s in seeds} for x in (a, b))
        p = paired_bootstrap(a, b)
        out[m] = with_training_variance(p, tv[m]) if p is not None and tv and m in tv else p
    return out


def seed_halves(high: Row | None, low: Row | None, scenes: Scenes | None) -> tuple[set[int], set[int]] | None:
    """Two disjoint halves (alternate seeds) of the seeds both rows ran, where they share two or more."""
    if scenes is None or high is None or low is None or high.recipe is None or low.recipe is None:
        return None
    a, b = scenes(high.recipe, MAIN_METRIC), scenes(low.recipe, MAIN_METRIC)
    shared = sorted(set(a or ()) & set(b or ()))
    return (set(shared[0::2]), set(shared[1::2])) if len(shared) >= 2 else None


def effect_size(p: Paired | None, verdict: str, paper: float | None) -> str:
    """Whether a decided comparison's interval excludes the paper's own difference, and on which side."""
    if p is None or p.lo is None or paper is None or verdict == INCONCLUSIVE:
        return ""
    return "smaller than the paper's" if p.hi < paper else "larger than the paper's" if p.lo > paper else ""


def evaluate(claim: Mapping, tables: Mapping[str, Table], metric: str = MAIN_METRIC,
             scenes: Scenes | None = None, tv: Variance | None = None) -> ClaimResult:
    """Check one claim against the built tables (paired where ``scenes`` gives per-scene scores,
    with the training variance ``tv``)."""
    rules = RULES.get(claim["id"], ())
    outcomes = []
    for comp in rules:
        table = tables.get(comp.table)
        high = table.find(comp.high) if table else None
        low = table.find(comp.low) if table else None
        paired = _paired(high, low, scenes, tv)
        if paired is not None and metric in paired:
            p = paired[metric]
            why = "" if p is not None and p.lo is not None else "no paired interval"
            if p is not None and p.lo is not None and p.lo <= 0 <= p.hi:
                why = "paired 95% interval contains 0"
            halves = seed_halves(high, low, scenes)
            split = None if halves is None else tuple(
                compare_paired((_paired(high, low, scenes, tv, h) or {}).get(metric)) for h in halves)
            o = Outcome(comp, high, low, compare_paired(p), why, paired, split)
            o.effect = effect_size(p, o.verdict, paper_difference(o, metric))
            outcomes.append(o)
            continue
        ours = [None if r is None else r.ours.get(metric) for r in (high, low)]
        outcomes.append(Outcome(comp, high, low, compare(*ours), _reason(high, low, metric)))
    return ClaimResult(claim["id"], claim["text"], claim.get("quoted"), claim["table"], outcomes)


def _name(row: Row | None) -> str:
    if row is None:
        return "?"
    return " / ".join(x.replace(" (reported by the paper)", "") for x in row.labels if x != "-")


def _gain(hi: float | None, lo: float | None) -> str:
    return "" if hi is None or lo is None or lo == 0 else f" ({hi / lo - 1:+.1%})"


def _ours(s: Summary | None) -> str:
    if s is None:
        return "—"
    return f"{s.mean:.3f} ± {s.half:.3f}" if s.has_ci else f"{s.mean:.3f} (CI n/a)"


def _diff(p: Paired | None) -> str:
    """A paired difference as ``+0.030 [+0.010, +0.050]``."""
    if p is None:
        return "—"
    return f"{p.diff:+.3f}" + (f" [{p.lo:+.3f}, {p.hi:+.3f}]" if p.lo is not None else "")


def paper_values(o: Outcome, metric: str = MAIN_METRIC) -> tuple[float | None, float | None]:
    """The paper's own ``metric`` of the high and the low row, from its tables (None where a row lacks it)."""
    return tuple(None if r is None else r.paper.get(metric) for r in (o.high, o.low))


def paper_difference(o: Outcome, metric: str = MAIN_METRIC) -> float | None:
    """The paper's own ``high - low`` of ``metric`` (None where a row lacks it)."""
    ph, pl = paper_values(o, metric)
    return None if ph is None or pl is None else ph - pl


def comparison_name(o: Outcome) -> str:
    return f"{_name(o.high)} vs {_name(o.low)}"


def _halves(o: Outcome) -> str:
    if o.halves is None:
        return "—"
    return " / ".join(o.halves) + ("" if o.stable else " (unstable)")


def claims_grid(results: Sequence[ClaimResult], metric: str = MAIN_METRIC, tv: Variance | None = None) -> Grid:
    """One short row per comparison: the paper's numbers, our paired differences, the seeds behind
    them, the verdicts and the two seed halves' verdicts."""
    rows = []
    for res in results:
        if not res.outcomes:
            rows.append([res.id, res.text, "no rule to check this claim", "—", "—", "—", "—", INCONCLUSIVE, "—",
                         res.verdict])
        for i, o in enumerate(res.outcomes):
            ph, pl = paper_values(o, metric)
            paper = f"{'—' if ph is None else f'{ph:.3f}'} vs {'—' if pl is None else f'{pl:.3f}'}" + _gain(ph, pl)
            p = (o.paired or {}).get(metric)
            if o.paired:
                ours, action = _diff(p), _diff(o.paired.get("action"))
            else:
                oh, ol = (None if r is None else r.ours.get(metric) for r in (o.high, o.low))
                ours, action = f"{_ours(oh)} vs {_ours(ol)}", "—"
            notes = [x for x in (o.why, o.effect) if x]
            verdict = o.verdict + (f" ({'; '.join(notes)})" if notes else "")
            rows.append([res.id, res.text if i == 0 else "", comparison_name(o), paper, ours, action,
                         "—" if p is None else str(p.seeds), verdict, _halves(o), res.verdict])
    n = sum(len(r.outcomes) for r in results)
    checked, unstable = stability(results)
    t = (tv or {}).get(metric)
    variance = (f"widened by training variance (var = scene variance + 2 s^2 / seeds; s = {t.sd:.4f}, the "
                f"between-seed SD of a model's mean {metric.upper()} pooled over {t.recipes} recipe(s) with at least "
                f"{REPLICATE_SEEDS} seeds, {t.df} degrees of freedom; Student-t at the Welch-Satterthwaite degrees "
                "of freedom)" if t else f"of the test scenes alone (no recipe ran {REPLICATE_SEEDS} seeds, so no "
                "training variance is in it)")
    caption = (f"The paper's claims, one row per comparison \"A vs B\" (the paper says A is better); {n} comparisons, "
               f"so at 95% about {0.05 * n:.1f} could be decided by chance. Paper: its {metric.upper()} of A and B "
               f"from its tables (its relative gain). Ours: the paired difference A - B of {metric.upper()} and of "
               "exact-action accuracy on the same test scenes and seeds, with its 95% interval: the paired "
               f"bootstrap over scenes within seeds, {variance}; where a row is not ours (an outside model) or "
               "has no per-scene scores, the two means with their 95% t-intervals over seeds. A comparison agrees "
               f"when the {metric.upper()} interval lies above 0, disagrees when below (unpaired: when the intervals "
               "are disjoint), else it is inconclusive; a decided one whose interval excludes the paper's own "
               "difference says so; a claim disagrees if any comparison does and agrees if all do. Seed halves: "
               "the verdicts on two disjoint halves of the shared seeds (alternate seeds); "
               f"{checked} comparison(s) had two halves, {unstable} of them unstable. The forest plot "
               "(figures/claims.png) shows the same differences.")
    headers = ["claim", "the paper says", "comparison", f"paper {metric.upper()}", f"ours {metric.upper()} A - B",
               "ours action A - B", "seeds", "verdict", "seed halves", "claim verdict"]
    return Grid("claims", caption, headers, rows, (0.09, 0.14, 0.13, 0.11, 0.12, 0.12, 0.04, 0.11, 0.08, 0.06))


def evaluate_all(claims: Sequence[Mapping], tables: Mapping[str, Table],
                 scenes: Scenes | None = None, tv: Variance | None = None) -> list[ClaimResult]:
    return [evaluate(c, tables, scenes=scenes, tv=tv) for c in claims]


def stability(results: Sequence[ClaimResult]) -> tuple[int, int]:
    """(comparisons checked on two seed halves, those whose halves decide differently)."""
    checked = [o.stable for r in results for o in r.outcomes if o.stable is not None]
    return len(checked), sum(not s for s in checked)
