"""The paper's claims (``paper_results.yaml`` ``claims:``) checked against the reproduction.

Each claim is a fixed list of comparisons "row A beats row B" in one table (:data:`RULES`,
written from the paper's text, not from our results). The verdict uses **SMS**, the paper's
headline metric (Sec. IV-B: "the following text compares the results of SMS"):

* a comparison **agrees** when both rows have a 95 % interval (two or more seeds) and the
  intervals are disjoint with A above B; it **disagrees** when they are disjoint with A below
  B; otherwise it is **inconclusive** (the intervals overlap, a single seed, or a row not run);
* a claim disagrees if any of its comparisons disagrees, agrees if all agree, else it is
  inconclusive.

The paper's own numbers for each comparison (and its relative gain, computed from its tables,
beside the figure its text quotes) are shown next to ours, as is how many of the five text
metrics put our means in the claimed order (point estimates, for information only).
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Sequence

from socialnav_moe.report.render import Grid
from socialnav_moe.report.stats import Summary, overlap
from socialnav_moe.report.tables import MAIN_METRIC, TEXT, Row, Table

AGREES, DISAGREES, INCONCLUSIVE = "agrees", "disagrees", "inconclusive"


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


def evaluate(claim: Mapping, tables: Mapping[str, Table], metric: str = MAIN_METRIC) -> ClaimResult:
    """Check one claim against the built tables."""
    rules = RULES.get(claim["id"], ())
    outcomes = []
    for comp in rules:
        table = tables.get(comp.table)
        high = table.find(comp.high) if table else None
        low = table.find(comp.low) if table else None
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


def _in_order(o: Outcome) -> tuple[int, int]:
    """(text metrics with our means in the claimed order, metrics compared)."""
    if o.high is None or o.low is None:
        return 0, 0
    pairs = [(o.high.ours.get(m.key), o.low.ours.get(m.key)) for m in TEXT]
    pairs = [(h, lo) for h, lo in pairs if h is not None and lo is not None]
    return sum(h.mean > lo.mean for h, lo in pairs), len(pairs)


def claims_grid(results: Sequence[ClaimResult], metric: str = MAIN_METRIC) -> Grid:
    rows = []
    for res in results:
        paper, ours = [], []
        good = total = 0
        for o in res.outcomes:
            desc = f"{_name(o.high)} vs {_name(o.low)}"
            ph = o.high.paper.get(metric) if o.high else None
            pl = o.low.paper.get(metric) if o.low else None
            paper.append(f"{desc}: {'—' if ph is None else f'{ph:.3f}'} vs {'—' if pl is None else f'{pl:.3f}'}"
                         + _gain(ph, pl))
            oh, ol = (None if r is None else r.ours.get(metric) for r in (o.high, o.low))
            ours.append(f"{desc}: {_ours(oh)} vs {_ours(ol)}"
                        + _gain(oh.mean if oh else None, ol.mean if ol else None) + f" -> {o.verdict}"
                        + (f" ({o.why})" if o.why else ""))
            g, t = _in_order(o)
            good, total = good + g, total + t
        if not res.outcomes:
            ours.append("no rule to check this claim")
        quoted = f" (text: {res.quoted})" if res.quoted else ""
        rows.append([res.id, f"{res.text}{quoted}", res.table, "; ".join(paper), "; ".join(ours),
                     f"{good}/{total}" if total else "—", res.verdict])
    caption = (f"The paper's claims against the reproduction. Verdict on {metric.upper()}, the paper's "
               "headline metric: agrees when every comparison's 95% t-intervals over seeds are disjoint "
               "in the claimed order, disagrees when any is disjoint in the opposite order, otherwise "
               "inconclusive (intervals overlap, a single seed, or a model not run). Gains in brackets "
               "are computed from the tables. The last but one column counts the text metrics "
               "(BERTScore-P/R/F1, SBERT-cos, SMS) whose means are in the claimed order.")
    headers = ["claim", "the paper says", "table", f"paper ({metric.upper()})",
               f"ours ({metric.upper()}, mean ± 95% CI)", "text metrics in claimed order (ours)", "verdict"]
    return Grid("claims", caption, headers, rows, (0.09, 0.14, 0.07, 0.2, 0.23, 0.05, 0.07))


def evaluate_all(claims: Sequence[Mapping], tables: Mapping[str, Table]) -> list[ClaimResult]:
    return [evaluate(c, tables) for c in claims]
