"""The paper's nine tables, reproduced: one generic builder driven by a small spec per table.

A table's rows are its recipes (``config.table_recipes``, the config's order), each beside the
paper row it reproduces (matched on the spec's ``match`` fields); rows of outside models the
paper compares with (GPT-4o, Claude) show the paper's value only, labelled "reported by the
paper", unless metrics of such a model are given (``extra``). Every paper metric is a pair of
columns (paper, ours); the action scores are extra columns (ours only). A reproduced cell is a
:class:`~socialnav_moe.report.stats.Summary` over the seeds; the best of each column is bold.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Iterable, Mapping, Sequence

from socialnav_moe.config import Recipe, parse_rft
from socialnav_moe.report.stats import Summary, best_rows, summarize

OURS = "SocialNav-MoE"
MAIN_METRIC = "sms"  # the paper's headline metric (Sec. IV-B compares SMS)


@dataclasses.dataclass(frozen=True)
class Metric:
    """One metric column: ``key`` in metrics.json, ``paper_key`` in the paper's rows (None:
    ours only), ``scale`` applied to ours, ``paper_scale`` to the paper's value (the paper gives
    parameters in billions, metrics.json counts them), which way is better, the format
    (``"count"``: K / M / B), and whether it can vary between seeds (``seeded``; a quantity that
    cannot, like a parameter count, shows no interval)."""

    key: str
    title: str
    paper_key: str | None = None
    scale: float = 1.0
    better: str | None = "high"
    fmt: str = ".3f"
    paper_scale: float = 1.0
    seeded: bool = True


@dataclasses.dataclass(frozen=True)
class Label:
    """One label column: the recipe's (or paper row's) field ``attr``, shown through ``fmt``;
    ``default`` stands in for a field recipes do not have (e.g. the model name)."""

    header: str
    attr: str
    fmt: Callable[[object], str] = str
    default: object = None

    def ours(self, recipe: Recipe) -> str:
        return self.fmt(getattr(recipe, self.attr, self.default))

    def paper(self, row: Mapping) -> str:
        value = row.get(self.attr)
        return "-" if value is None else self.fmt(value)


@dataclasses.dataclass(frozen=True)
class TableSpec:
    key: str
    number: str
    labels: tuple[Label, ...]
    match: tuple[str, ...]
    metrics: tuple[Metric, ...]
    note: str = ""  # appended to the caption; {hardware} names where our timings were taken


TEXT = tuple(Metric(k, t, k) for k, t in (
    ("bertscore_p", "BERTScore-P"), ("bertscore_r", "BERTScore-R"), ("bertscore_f1", "BERTScore-F1"),
    ("sbert_cos", "SBERT-cos"), ("sms", "SMS")))
ACTION = (
    Metric("action_accuracy", "Action acc."), Metric("direction_accuracy", "Direction acc."),
    Metric("speed_accuracy", "Speed acc."), Metric("acceptable_rate", "Acceptable"),
    Metric("collision_rate", "Collision", better="low"), Metric("intrusion_rate", "Intrusion", better="low"),
    Metric("group_cut_rate", "Group cut", better="low"),
    Metric("unparseable_rate", "Unparseable", better="low"))
EFFICIENCY = (
    Metric("params_total", "Parameters", "params_b", 1.0, "low", "count", 1e9, seeded=False),
    Metric("params_active", "Active parameters", None, 1.0, "low", "count", seeded=False),
    Metric("fps", "FPS", "fps", 1.0, "high", ".3f"),
    Metric("fps_batched", "Throughput (frames/s, batched)", None, 1.0, "high", ".1f"))
ACCURACY = TEXT + ACTION
# Has MoE fine-tuning changed the model? (evaluate/score.py: moe_metrics)
MOE = (Metric("expert_divergence", "Expert divergence", better=None),
       Metric("routing_entropy", "Routing entropy (nats)", better=None))

NAMES = {"phi": "Phi-2", "qwen": "Qwen1.5", "stablelm": "StableLM-2", "siglip": "SigLIP", "clip": "CLIP"}
REWARD_NAMES = {"hard": "Hard level", "char": "Character level", "ssr": "SSR"}
TURNS = {"multi": "Multi-turn", "single": "Single-turn"}


def name(value: object) -> str:
    return NAMES.get(str(value), str(value))


def rft_name(slug: object) -> str:
    method, reward = parse_rft(str(slug))
    if method == "none":
        return "none"
    return method.upper() + ("" if reward is None else f"+{reward.upper() if reward == 'ssr' else reward.capitalize()}")


def _reward(slug: object) -> str:
    reward = parse_rft(str(slug))[1]
    return REWARD_NAMES.get(reward, str(reward))


def _with_rft(slug: object) -> str:
    return "w/o RFT" if slug == "none" else f"w/ RFT ({rft_name(slug)})"


MODEL = Label("Model", "model", default=OURS)
SPECS: dict[str, TableSpec] = {s.key: s for s in (
    TableSpec("table1_efficiency", "I", (MODEL, Label("SLM", "slm", name), Label("Vision encoder", "vision", name)),
              (), EFFICIENCY,
              "Our FPS: the action turn at batch size 1 after a warm-up, on {hardware}, beside the "
              "paper's GPU; throughput: the same turn in the batched evaluation."),
    TableSpec("table2_accuracy", "II", (MODEL, Label("Training dataset", "dataset", lambda d: f"{d} dataset".capitalize())),
              ("dataset",), ACCURACY),
    TableSpec("table3_slm", "III", (Label("SLM", "slm", name),), ("slm",), ACCURACY),
    TableSpec("table4_topk", "IV", (Label("Experts", "experts"), Label("Top-k", "top_k")), ("experts", "top_k"), ACCURACY + MOE),
    TableSpec("table5_vision", "V", (Label("Vision encoder", "vision", name),), ("vision",), ACCURACY),
    TableSpec("table6_vision_training", "VI", (Label("Training paradigm", "vision_frozen", lambda f: "Frozen" if f else "Trained"),),
              ("vision_frozen",), ACCURACY),
    TableSpec("table7_rft", "VII", (Label("RFT", "rft", rft_name),), ("rft",), ACCURACY),
    TableSpec("table8_reward", "VIII", (Label("Reward type", "rft", _reward),), ("rft",), ACCURACY),
    TableSpec("table9_turns", "IX", (Label("SocialNav-MoE", "rft", _with_rft), Label("Train", "turns", TURNS.get),
                                     Label("Inference", "turns", TURNS.get)), ("rft", "turns"), ACCURACY),
)}


@dataclasses.dataclass(frozen=True)
class Column:
    metric: Metric
    source: str  # "paper" | "ours"

    @property
    def id(self) -> str:
        return f"{self.metric.key}:{self.source}"


@dataclasses.dataclass
class Row:
    labels: list[str]
    paper: dict[str, float | None]
    ours: dict[str, Summary | None]
    selector: dict            # recipe fields, or {"model": name} for other models
    recipe: Recipe | None = None

    def value(self, col: Column) -> float | Summary | None:
        return (self.paper if col.source == "paper" else self.ours).get(col.metric.key)


@dataclasses.dataclass
class Table:
    spec: TableSpec
    caption: str
    columns: list[Column]
    rows: list[Row]
    bold: set[tuple[int, str]]
    n_seeds: int = 1

    def find(self, selector: Mapping) -> Row | None:
        """The first row whose selector holds every item of ``selector``."""
        for row in self.rows:
            if all(row.selector.get(k) == v for k, v in selector.items()):
                return row
        return None


def summarize_metric(runs: Sequence[Mapping] | None, metric: Metric) -> Summary | None:
    """Mean and CI of one metric over the seeds' metrics.json (scaled), None if absent."""
    if not runs:
        return None
    s = summarize(r.get(metric.key) for r in runs)
    if s is None or metric.scale == 1.0:
        return s
    k = metric.scale
    return Summary(s.mean * k, None if s.lo is None else s.lo * k, None if s.hi is None else s.hi * k, s.n)


def _row(spec: TableSpec, labels: list[str], paper: Mapping | None, runs: Sequence[Mapping] | None,
         selector: dict, recipe: Recipe | None = None) -> Row:
    pvals = {m.key: _paper_value(paper, m) for m in spec.metrics}
    return Row(labels, pvals, {m.key: summarize_metric(runs, m) for m in spec.metrics}, selector, recipe)


def _paper_value(paper: Mapping | None, m: Metric) -> float | None:
    value = None if paper is None or m.paper_key is None else paper.get(m.paper_key)
    return None if value is None else value * m.paper_scale


def _matches(spec: TableSpec, recipe: Recipe, paper: Mapping) -> bool:
    return all(paper.get(k) == getattr(recipe, k) for k in spec.match)


def columns_for(spec: TableSpec, rows: list[Row]) -> list[Column]:
    cols = []
    for m in spec.metrics:
        if m.paper_key is not None:
            cols += [Column(m, "paper"), Column(m, "ours")]
        elif any(r.ours.get(m.key) is not None for r in rows):
            cols.append(Column(m, "ours"))
    return cols


def bold_cells(columns: list[Column], rows: list[Row]) -> set[tuple[int, str]]:
    out = set()
    for col in columns:
        values = [row.value(col) for row in rows]
        values = [v.mean if isinstance(v, Summary) else v for v in values]
        out |= {(i, col.id) for i in best_rows(values, col.metric.better, col.metric.fmt)}
    return out


def hardware_text(runs: Iterable[Sequence[Mapping]]) -> str:
    """Where the timings of ``runs`` were taken, from their ``system.hardware`` (distinct values)."""
    seen = []
    for per_seed in runs:
        for m in per_seed:
            hw = (m.get("system") or {}).get("hardware") or {}
            if hw:
                text = (f"{hw.get('device_name') or hw.get('processor')} ({hw.get('device')}, "
                        f"{hw.get('cpu_count')} cores, {hw.get('torch_threads')} torch thread(s); "
                        "other jobs may share it)")
                if text not in seen:
                    seen.append(text)
    return "; ".join(seen) or "unrecorded hardware"


def caption(spec: TableSpec, paper_caption: str, profile: str, n_seeds: int, hardware: str = "") -> str:
    ci = "mean ± 95% t-interval over" if n_seeds > 1 else "one run (CI n/a),"
    note = (" " + spec.note.format(hardware=hardware)) if spec.note else ""
    return (f"Table {spec.number}: {paper_caption} Reproduction on profile {profile}: {ci} "
            f"{n_seeds} seed{'s' if n_seeds != 1 else ''} ('n=' marks a cell with fewer); "
            "paper: the value the paper reports. "
            "Best of each column in bold. Model names give the architecture; the profile sets its size."
            + note)


def build_table(spec: TableSpec, paper_table: Mapping, recipes: Iterable[Recipe],
                runs: Mapping[Recipe, Sequence[Mapping]], profile: str, n_seeds: int,
                extra: Mapping[str, Sequence[Mapping]] | None = None) -> Table:
    """One reproduced table. ``extra``: more models (label -> per-seed metrics); a label naming
    one of the paper's outside models fills that row's reproduced cells."""
    paper_rows = list(paper_table["rows"])
    others = [p for p in paper_rows if p.get("model") not in (None, OURS)]
    ours_rows = [p for p in paper_rows if p.get("model") in (None, OURS)]
    extra = dict(extra or {})
    rows: list[Row] = []
    for p in others:
        runs_p = extra.pop(p["model"], None)
        labels = [lab.paper(p) for lab in spec.labels]
        if runs_p is None:
            labels[0] += " (reported by the paper)"
        rows.append(_row(spec, labels, p, runs_p, {"model": p["model"]}))
    used: list[Mapping] = []
    for r in dict.fromkeys(recipes):
        p = next((p for p in ours_rows if _matches(spec, r, p) and not any(p is u for u in used)), None)
        if p is not None:
            used.append(p)
        rows.append(_row(spec, [lab.ours(r) for lab in spec.labels], p, runs.get(r), r.to_dict(), r))
    for p in ours_rows:
        if not any(p is u for u in used):
            labels = [lab.paper(p) for lab in spec.labels]
            labels[-1] += " (not run)"
            rows.append(_row(spec, labels, p, None, {k: p.get(k) for k in spec.match}))
    for label, runs_x in extra.items():
        rows.append(_row(spec, [label] + ["-"] * (len(spec.labels) - 1), None, runs_x, {"model": label}))
    columns = columns_for(spec, rows)
    hardware = hardware_text(runs.get(r) or () for r in dict.fromkeys(recipes))
    return Table(spec, caption(spec, paper_table["caption"], profile, n_seeds, hardware), columns, rows,
                 bold_cells(columns, rows), n_seeds)
