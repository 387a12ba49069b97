"""Typed settings: one frozen dataclass per settings block of ``config.yaml``, built once from the
validated config (:func:`profile_settings`), with the defaults of the optional keys here and
nowhere else (the schema checks types and ranges; it holds no defaults).

As litgpt's ``TrainArgs`` and TRL's configs: a stage reads ``settings.sft.lr``, never
``float(cfg["profiles"][p]["train"]["sft"]["lr"])``. ``profiles.<p>``'s blocks map to:

* ``data`` -> :class:`SyntheticData` or :class:`SneiData` (``source``), ``augment`` ->
  :class:`AugmentSettings`;
* ``model`` -> :class:`ModelSettings` (tiny sizes, or the paper's checkpoints);
* ``pretrain_vision`` -> :class:`PretrainVisionSettings` (smoke/tiny);
* ``train.align`` / ``train.sft`` / ``train.moeft`` -> :class:`StageSettings`, ``train.rft`` ->
  :class:`RFTSettings`;
* ``metrics`` -> :class:`MetricSettings` (the SSR reward's scorer), ``eval`` ->
  :class:`EvalSettings` (its BERTScore falls back to the SSR scorer).
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, Mapping

from socialnav_moe import config as C
from socialnav_moe.training_settings import (
    AlignSettings,
    MoEFTSettings,
    PretrainLMSettings,
    RFTSettings,
    SFTSettings,
    StageSettings,
)


def _build(cls, block: Mapping[str, Any] | None):
    """``cls(**block)``: the schema has validated the keys and their types."""
    return cls(**dict(block or {}))


@dataclasses.dataclass(frozen=True)
class SyntheticData:
    """The generated SNEI-like set (smoke/tiny)."""

    source: str
    n_train: int
    n_test: int
    image_size: int
    pretrain_scenes: int
    seed: int
    annotator: str = "sampled"  # drawn among the acceptable actions; "preferred": the planner's choice
    n_val: int = 0              # validation scenes (val.jsonl): for choices, so test stays for the report


@dataclasses.dataclass(frozen=True)
class SneiFiles:
    annotations: str
    images: str
    n_test: int
    split_seed: int
    test_ids: str | None = None


@dataclasses.dataclass(frozen=True)
class SneiData:
    """Real SNEI (paper profile): the annotation file, the images and the test split."""

    source: str
    snei: SneiFiles

    @classmethod
    def from_dict(cls, d: Mapping) -> "SneiData":
        return cls(source=d["source"], snei=_build(SneiFiles, d["snei"]))


@dataclasses.dataclass(frozen=True)
class AugmentSettings:
    seed: int
    copies: int


@dataclasses.dataclass(frozen=True)
class VisionSizes:
    image_size: int
    patch: int
    hidden: int
    layers: int
    heads: int
    intermediate: int


@dataclasses.dataclass(frozen=True)
class TextSizes:
    hidden: int
    layers: int
    heads: int
    intermediate: int
    vocab_size: int
    max_positions: int


@dataclasses.dataclass(frozen=True)
class ModelSettings:
    """Tiny models built from configs (``vision`` and ``text``) or published ``checkpoints``."""

    vision: VisionSizes | None = None
    text: TextSizes | None = None
    checkpoints: Mapping[str, str] | None = None

    @classmethod
    def from_dict(cls, d: Mapping) -> "ModelSettings":
        return cls(vision=_build(VisionSizes, d["vision"]) if "vision" in d else None,
                   text=_build(TextSizes, d["text"]) if "text" in d else None,
                   checkpoints=dict(d["checkpoints"]) if "checkpoints" in d else None)

    def sizes(self) -> dict[str, int]:
        """The ``sizes`` argument of :func:`socialnav_moe.model.build.build`."""
        if self.text is None or self.vision is None:
            raise ValueError("this profile builds no tiny model (no model.text / model.vision)")
        t, v = self.text, self.vision
        return dict(hidden=t.hidden, layers=t.layers, heads=t.heads, intermediate=t.intermediate,
                    max_positions=t.max_positions, image_size=v.image_size, patch=v.patch,
                    vision_hidden=v.hidden, vision_layers=v.layers, vision_heads=v.heads,
                    vision_intermediate=v.intermediate)


@dataclasses.dataclass(frozen=True)
class PretrainVisionSettings:
    steps: int
    batch_size: int
    lr: float
    weight_decay: float
    caption_hidden: int
    seed: int


@dataclasses.dataclass(frozen=True)
class MetricSettings:
    """The SSR reward's BERTScore scorer (``minilm`` = the bundled all-MiniLM-L6-v2)."""

    ssr_model: str = "minilm"
    ssr_layers: int = 6


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """The evaluation's metrics: BERTScore (model, layer, rescaling), SBERT and SMS vectors, the
    closed-loop horizon. Unset, BERTScore uses the SSR scorer (:func:`eval_from_block`)."""

    bertscore_model: str = "minilm"
    bertscore_layers: int | None = 6    # None: bert_score's layer for the model
    rescale_with_baseline: bool = True  # bert_score's baseline file, else the project's
    baseline_pairs: int = 2000          # the project's baseline: unrelated sentence pairs
    sbert_model: str = "minilm"
    horizon_s: float = 2.0


def eval_from_block(block: Mapping | None, metrics: MetricSettings) -> EvalSettings:
    """``profiles.<p>.eval``; BERTScore falls back to the SSR scorer of ``metrics`` (its layer
    too), a named model without a layer to bert_score's layer for it (None here)."""
    block = dict(block or {})
    if "bertscore_model" not in block:
        block.update(bertscore_model=metrics.ssr_model,
                     bertscore_layers=block.get("bertscore_layers", metrics.ssr_layers))
    else:
        block.setdefault("bertscore_layers", None)
    return EvalSettings(**block)


@dataclasses.dataclass(frozen=True)
class BaselineSettings:
    """One ``baselines:`` entry: an OpenAI-compatible chat-completions model (the key is read
    from the environment variable ``api_key_env``, never stored)."""

    name: str | None
    base_url: str
    model: str
    api_key_env: str
    max_tokens: int = 256
    timeout_s: float = 60.0
    params_total: float | None = None   # an estimate, for the efficiency table


JOB_GROUPS = ("synth", "import_snei", "augment", "tokenizer", "pretrain_vision", "pretrain_lm",
              "align", "sft", "rft", "moeft", "evaluate", "checks", "report")


@dataclasses.dataclass(frozen=True)
class JobResources:
    """What one job of a rule group asks the scheduler for (``profiles.<p>.resources.<group>``):
    Snakemake's ``threads`` and its ``gpu``, ``mem_mb``, ``runtime`` (minutes) and
    ``cpus_per_gpu`` resources, which the SLURM executor turns into the job's request."""

    threads: int = 1
    gpu: int = 0
    mem_mb: int | None = None
    runtime: int | None = None
    cpus_per_gpu: int | None = None
    launcher: str | None = None         # gpu > 1: the accelerate config file (one process per GPU)

    def resources(self) -> dict[str, int]:
        """The Snakemake ``resources`` of a job: those set, a GPU only where one is asked for."""
        out = {k: getattr(self, k) for k in ("mem_mb", "runtime") if getattr(self, k) is not None}
        if self.gpu:
            out["gpu"] = self.gpu
            if self.cpus_per_gpu:
                out["cpus_per_gpu"] = self.cpus_per_gpu
        return out


@dataclasses.dataclass(frozen=True)
class CheckSettings:
    """The data checks of a synthetic set (``check-visibility``, ``check-stated-facts``)."""

    visibility_scenes: int = 4000      # probe training scenes, from the pretraining corpus
    visibility_heldout: int = 1000     # held-out scenes, from the fine-tuning stream
    visibility_epochs: int = 15
    twin_samples: int = 40             # twins per test scene of the determinacy check (0: none)


@dataclasses.dataclass(frozen=True)
class ProfileSettings:
    """Every settings block of one profile, typed."""

    name: str
    seeds: tuple[int, ...]
    data: SyntheticData | SneiData
    augment: AugmentSettings
    model: ModelSettings
    pretrain_vision: PretrainVisionSettings | None
    pretrain_lm: PretrainLMSettings | None   # smoke/tiny: the text-only LM pretraining before Step I
    align: AlignSettings
    sft: SFTSettings
    moeft: MoEFTSettings
    rft: RFTSettings
    metrics: MetricSettings
    eval: EvalSettings
    table_seeds: Mapping[str, int] = dataclasses.field(default_factory=dict)
    resources: Mapping[str, JobResources] = dataclasses.field(default_factory=dict)
    checks: CheckSettings | None = None  # the dataset report's data checks (synthetic sets only)
    # The top level of the config, the same for every profile:
    action_question: tuple[str, ...] = C.ACTION_QUESTION  # phrases that find the action turn
    baselines: Mapping[str, "BaselineSettings"] = dataclasses.field(default_factory=dict)

    @property
    def action_regex(self) -> re.Pattern:
        """The action question as one pattern (records without turn kinds)."""
        return C.action_question_regex(self.action_question)

    def job(self, group: str) -> JobResources:
        """The resources of one job of ``group`` (:data:`JOB_GROUPS`; unlisted: one thread)."""
        if group not in JOB_GROUPS:
            raise ValueError(f"unknown job group {group!r}; expected one of {JOB_GROUPS}")
        return self.resources.get(group, JobResources())

    def seeds_for(self, table: str) -> tuple[int, ...]:
        """The seeds a table's recipes run with: the first ``table_seeds[table]`` of ``seeds``
        (all of them for an unlisted table)."""
        return self.seeds[:self.table_seeds.get(table, len(self.seeds))]

    @property
    def synthetic(self) -> bool:
        return self.data.source == "synthetic"

    def stage(self, name: str) -> StageSettings:
        """The settings of the SFT-style stage ``pretrain_lm``, ``align``, ``sft`` or ``moeft``."""
        if name not in ("pretrain_lm", "align", "sft", "moeft") or getattr(self, name) is None:
            raise ValueError(f"no SFT-style stage {name!r} in profile {self.name!r}")
        return getattr(self, name)


def from_profile_block(name: str, p: Mapping) -> ProfileSettings:
    """:class:`ProfileSettings` of a validated ``profiles.<name>`` block."""
    data = p["data"]
    metrics = _build(MetricSettings, p.get("metrics"))
    train = p["train"]
    return ProfileSettings(
        name=name, seeds=tuple(p["seeds"]),
        data=SneiData.from_dict(data) if data["source"] == "snei" else _build(SyntheticData, data),
        augment=_build(AugmentSettings, p["augment"]), model=ModelSettings.from_dict(p["model"]),
        pretrain_vision=_build(PretrainVisionSettings, p["pretrain_vision"]) if "pretrain_vision" in p else None,
        pretrain_lm=_build(PretrainLMSettings, train["pretrain_lm"]) if "pretrain_lm" in train else None,
        align=_build(AlignSettings, train["align"]), sft=_build(SFTSettings, train["sft"]),
        moeft=_build(MoEFTSettings, train["moeft"]), rft=RFTSettings.from_block(train["rft"]),
        metrics=metrics, eval=eval_from_block(p.get("eval"), metrics),
        table_seeds=dict(p.get("table_seeds") or {}),
        resources={k: _build(JobResources, v) for k, v in (p.get("resources") or {}).items()},
        checks=_build(CheckSettings, p["checks"]) if "checks" in p else None)


def profile_settings(cfg: Mapping, profile: str | None = None) -> ProfileSettings:
    """The typed settings of ``profile`` (default: the config's ``profile``) of a validated config."""
    name = profile or cfg["profile"]
    return dataclasses.replace(
        from_profile_block(name, cfg["profiles"][name]),
        action_question=tuple(cfg.get("action_question") or C.ACTION_QUESTION),
        baselines={b["name"]: BaselineSettings(**b) for b in cfg.get("baselines") or []})
