"""Load and validate config.yaml; resolve recipes (the paper's ablations) into output paths.

A *recipe* fixes every choice of one trained model (docs/architecture.md): the language model, the vision
encoder and whether it is frozen, single- or multi-turn, original or augmented data, the RFT
method and reward, and the MoE size. Each ablation row is an override of the final recipe.
"""

from __future__ import annotations

import dataclasses
import re
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from socialnav_moe.errors import InputError

SCHEMA_FILE = "config.schema.yaml"
RFT_METHODS = ("none", "dpo", "grpo", "gspo")
REWARDS = ("hard", "char", "ssr")


class ConfigError(InputError):
    """A config value that the schema or a cross-field check rejects."""


@lru_cache(maxsize=1)
def schema() -> dict:
    text = resources.files("socialnav_moe").joinpath(SCHEMA_FILE).read_text(encoding="utf-8")
    return yaml.safe_load(text)


# The stages that may run as one process per GPU (``accelerate launch``): TRL trainers.
MULTI_GPU_GROUPS = ("align", "sft", "rft", "moeft")


def validate(cfg: dict, file: str | Path = "config.yaml") -> dict:
    """Validate ``cfg`` against the schema; raise one ConfigError naming the first bad key."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema())
    error = jsonschema.exceptions.best_match(validator.iter_errors(cfg))
    if error is not None:
        key = ".".join(str(p) for p in error.absolute_path) or "<top level>"
        raise ConfigError(file, error.message, record=key)
    for table, rows in cfg["ablations"].items():
        for i, row in enumerate(rows):
            moe = {**cfg["final"]["moe"], **row.get("moe", {})}
            if moe["top_k"] > moe["experts"]:
                raise ConfigError(file, f"top_k {moe['top_k']} > experts {moe['experts']}",
                                  record=f"ablations.{table}.{i}.moe")
    for name, profile in cfg["profiles"].items():
        problem = rft_problem(profile["train"]["rft"])
        if problem:
            raise ConfigError(file, problem, record=f"profiles.{name}.train.rft")
        for group, job in (profile.get("resources") or {}).items():
            where = f"profiles.{name}.resources.{group}"
            if job.get("gpu", 0) > 1 and group not in MULTI_GPU_GROUPS:
                raise ConfigError(file, f"gpu {job['gpu']}: only the training stages "
                                  f"({', '.join(MULTI_GPU_GROUPS)}) run on several GPUs", record=where)
            if job.get("gpu", 0) > 1 and not job.get("launcher"):
                raise ConfigError(file, f"gpu {job['gpu']} needs a launcher (an accelerate config "
                                  "file, e.g. workflow/accelerate/zero2.yaml)", record=where)
    return cfg


def rft_problem(rft: dict) -> str | None:
    """What is wrong with a ``train.rft`` block beyond its types, or None. Checked with the
    config, before any job starts (defaults as in ``settings.RFTSettings``)."""
    g, spg = rft.get("num_generations", 8), rft.get("steps_per_generation", 1)
    if rft["batch_size"] % g:
        return f"batch_size {rft['batch_size']} must be a multiple of num_generations {g}: every step takes whole groups"
    steps = rft.get("checkpoint_steps")
    if steps and steps % spg:
        return (f"checkpoint_steps {steps} must be a multiple of steps_per_generation {spg}: a checkpoint "
                "inside a rollout batch would resume with a fresh one")
    return None


def load(path: str | Path = "config.yaml", overrides: dict | None = None) -> dict:
    """Read, apply top-level ``overrides`` (e.g. ``{"profile": "smoke"}``) and validate."""
    path = Path(path)
    try:
        cfg = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(path, f"cannot read config: {exc}".splitlines()[0]) from None
    if not isinstance(cfg, dict):
        raise ConfigError(path, "config must be a mapping")
    cfg.update(overrides or {})
    return validate(cfg, path)


def parse_rft(value: str | dict) -> tuple[str, str | None]:
    """``"gspo-ssr"`` or ``{"method": "gspo", "reward": "ssr"}`` -> ``("gspo", "ssr")``."""
    if isinstance(value, dict):
        method, reward = value["method"], value.get("reward")
    else:
        method, _, reward = value.partition("-")
        reward = reward or None
    if method not in RFT_METHODS:
        raise ValueError(f"unknown RFT method {method!r}")
    if method in ("grpo", "gspo") and reward not in REWARDS:
        raise ValueError(f"RFT method {method} needs a reward in {REWARDS}, got {reward!r}")
    if method in ("none", "dpo") and reward is not None:
        raise ValueError(f"RFT method {method} takes no reward, got {reward!r}")
    return method, reward


def backbone(slm: str, vision: str) -> str:
    """``phi-siglip``: the language model and vision encoder of a recipe (Step I's folder)."""
    return f"{slm}-{vision}"


@dataclasses.dataclass(frozen=True, order=True)
class Recipe:
    """One trained model of the paper; fields in the order of the path scheme."""

    slm: str
    vision: str
    vision_frozen: bool
    turns: str
    dataset: str
    rft: str  # slug: none | dpo | grpo-ssr | ...
    experts: int
    top_k: int

    @classmethod
    def from_dict(cls, d: dict) -> "Recipe":
        method, reward = parse_rft(d["rft"])
        return cls(slm=d["slm"], vision=d["vision"], vision_frozen=bool(d["vision_frozen"]),
                   turns=d["turns"], dataset=d["dataset"],
                   rft=method if reward is None else f"{method}-{reward}",
                   experts=int(d["moe"]["experts"]), top_k=int(d["moe"]["top_k"]))

    @property
    def rft_method(self) -> str:
        return parse_rft(self.rft)[0]

    @property
    def rft_reward(self) -> str | None:
        return parse_rft(self.rft)[1]

    @property
    def backbone(self) -> str:
        return backbone(self.slm, self.vision)

    @property
    def sft_setting(self) -> str:
        return f"{'frozen' if self.vision_frozen else 'trained'}-{self.turns}-{self.dataset}"

    @property
    def moe_slug(self) -> str:
        return f"moe-e{self.experts}k{self.top_k}"

    # The recipe tags of the stages (MLflow ``recipe`` tag, metrics.json ``recipe``), each the
    # one before it plus a part: Step I ``backbone``, SFT ``sft_tag``, RFT ``rft_tag``, MoEFT
    # ``slug``; the workflow's rules build them with :meth:`from_wildcards`.
    @property
    def sft_tag(self) -> str:
        return f"{self.backbone}/{self.sft_setting}"

    @property
    def rft_tag(self) -> str:
        return f"{self.sft_tag}/{self.rft}"

    @property
    def slug(self) -> str:
        return f"{self.rft_tag}/{self.moe_slug}"

    @property
    def align_eval_tag(self) -> str:
        """The tag of the evaluation of the Step I (alignment-only) model."""
        return f"{self.backbone}/align"

    @classmethod
    def from_wildcards(cls, w) -> "Recipe":
        """The recipe of a rule's wildcards (``slm``, ``vision``, ``frozen``, ``turns``,
        ``dataset``, ``rft``, ``experts``, ``top_k``). Those a rule lacks take placeholders
        (``frozen``/``turns``/``dataset``: ``frozen-multi-original``, ``rft``: none, experts and
        top_k: 0), so only the tags of the stages up to the rule's own are meaningful."""
        frozen = getattr(w, "frozen", "frozen")
        if frozen not in ("frozen", "trained"):
            raise ValueError(f"frozen wildcard must be 'frozen' or 'trained', got {frozen!r}")
        return cls(slm=w.slm, vision=w.vision, vision_frozen=frozen == "frozen",
                   turns=getattr(w, "turns", "multi"), dataset=getattr(w, "dataset", "original"),
                   rft=getattr(w, "rft", "none"), experts=int(getattr(w, "experts", 0)),
                   top_k=int(getattr(w, "top_k", 0)))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def apply_override(final: dict, override: dict) -> Recipe:
    """Recipe of one ablation row: the final recipe with the row's fields replaced."""
    merged = {**final, **override}
    merged["moe"] = {**final["moe"], **override.get("moe", {})}
    return Recipe.from_dict(merged)


def final_recipe(cfg: dict) -> Recipe:
    return Recipe.from_dict(cfg["final"])


def table_recipes(cfg: dict) -> dict[str, list[Recipe]]:
    """Each table's rows as recipes, in the config's order."""
    return {t: [apply_override(cfg["final"], row) for row in rows]
            for t, rows in cfg["ablations"].items()}


def all_recipes(cfg: dict) -> list[Recipe]:
    """The union of the final recipe and every table's rows, each once, sorted."""
    recipes = {final_recipe(cfg)}
    for rows in table_recipes(cfg).values():
        recipes.update(rows)
    return sorted(recipes)


# ----------------------------------------------------------------------------- paths
def results_root(profile: str) -> Path:
    return Path("results") / profile


def data_dir(profile: str, dataset: str) -> Path:
    """``results/<profile>/data/<original|augmented|pretrain>``."""
    return results_root(profile) / "data" / dataset


def run_dir(profile: str, recipe: Recipe, seed: int) -> Path:
    """The final stage's folder of a recipe and seed (the path scheme of docs/architecture.md)."""
    return (results_root(profile) / recipe.backbone / recipe.sft_setting / f"seed{seed}" / "sft"
            / recipe.rft / recipe.moe_slug)


# Subfolder of a run's folder: the final model evaluated with blank images (does it use them?).
BLANK_IMAGES = "blank_images"


def shipped_foundation(cfg: dict) -> bool:
    """Whether the workflow takes the shipped foundation where it matches (default: yes)."""
    return str(cfg.get("shipped_foundation", True)).lower() != "false"


ACTION_QUESTION = (r"what should the robot do( next)?",)  # the config's `action_question` default


@lru_cache(maxsize=8)
def action_question_regex(phrases: tuple[str, ...] = ACTION_QUESTION) -> re.Pattern:
    """One case-insensitive pattern from the ``action_question`` phrases."""
    return re.compile("|".join(f"(?:{p})" for p in phrases or ACTION_QUESTION), re.IGNORECASE)
