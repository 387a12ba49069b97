"""Typed settings: every profile of config.yaml builds, defaults live in the dataclasses only,
the evaluation falls back to the SSR scorer, and the CLI resolves config and profile once."""

import dataclasses
from pathlib import Path

import pytest
import yaml

from socialnav_moe import cli, config
from socialnav_moe import settings as S
from socialnav_moe import training_settings as T
from socialnav_moe.context import load_context

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config.yaml"


@pytest.mark.parametrize("profile", ["smoke", "tiny", "paper"])
def test_every_profile_builds_typed_settings(profile):
    s = S.profile_settings(config.load(CONFIG), profile)
    assert s.name == profile and s.seeds and all(isinstance(x, int) for x in s.seeds)
    assert isinstance(s.sft, T.SFTSettings) and isinstance(s.moeft, T.MoEFTSettings) and isinstance(s.align, T.AlignSettings)
    assert isinstance(s.rft, T.RFTSettings) and isinstance(s.rft.grpo, T.GRPOSettings) and isinstance(s.rft.dpo, T.DPOSettings)
    assert s.rft.grpo.clip("gspo")[0] == s.rft.grpo.clip("gspo")[1]       # eq. 2: symmetric by default
    assert s.synthetic == (profile != "paper")
    if s.synthetic:
        assert s.model.sizes()["image_size"] == s.data.image_size
    else:
        assert s.model.checkpoints["phi"] == "microsoft/phi-2" and s.pretrain_vision is None


def test_the_schema_holds_no_defaults():
    """Defaults in one place: the dataclasses of settings.py."""
    text = (ROOT / "src" / "socialnav_moe" / "config.schema.yaml").read_text()
    assert "default" not in yaml.safe_load(text) and "(default" not in text and "# default" not in text


def test_unset_keys_take_the_dataclass_defaults():
    cfg = config.load(CONFIG)
    block = cfg["profiles"]["tiny"]
    s = S.from_profile_block("tiny", {**block, "train": {**block["train"], "sft": {"epochs": 1, "lr": 0.1, "batch_size": 2}}})
    assert s.sft == T.SFTSettings(epochs=1, lr=0.1, batch_size=2)
    assert s.sft.warmup_ratio == 0.03 and s.sft.group_by_length is False


def test_rft_settings_split_the_flat_block_into_method_groups():
    rft = T.RFTSettings.from_block({"epochs": 1, "lr": 1e-5, "batch_size": 8, "num_generations": 4, "beta": 0.1,
                                    "epsilon_gspo": 1e-3, "dpo_beta": 0.2, "dpo_batch_size": 2, "eval_samples": 3})
    assert (rft.grpo.num_generations, rft.grpo.beta, rft.grpo.epsilon_gspo) == (4, 0.1, 1e-3)
    assert (rft.dpo.beta, rft.dpo.batch_size, rft.eval_samples, rft.batch_size) == (0.2, 2, 3, 8)
    assert rft.grpo.temperature == T.GRPOSettings().temperature      # unset: the group's default
    with pytest.raises(TypeError):
        T.RFTSettings.from_block({"epochs": 1, "lr": 1e-5, "batch_size": 8, "dpo_nonsense": 1})


def test_a_stage_specific_key_belongs_to_its_stage_only():
    cfg = config.load(CONFIG)
    cfg["profiles"]["smoke"]["train"]["sft"]["aux_loss_coef"] = 0.1      # a MoE fine-tuning key
    with pytest.raises(config.ConfigError, match="sft"):
        config.validate(cfg, "config.yaml")


def test_eval_falls_back_to_the_ssr_scorer():
    ssr = S.MetricSettings("bert-base-uncased", 9)
    assert (S.eval_from_block(None, ssr).bertscore_model, S.eval_from_block(None, ssr).bertscore_layers) == \
        ("bert-base-uncased", 9)
    named = S.eval_from_block({"bertscore_model": "roberta-large"}, ssr)
    assert named.bertscore_layers is None                        # bert_score's layer for the model
    assert S.eval_from_block({"horizon_s": 3.0}, ssr).horizon_s == 3.0


def test_settings_are_frozen():
    s = S.profile_settings(config.load(CONFIG), "smoke")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.sft.lr = 1.0


def test_context_resolves_config_and_profile_once(tmp_path, monkeypatch):
    ctx = load_context(str(CONFIG), "smoke")
    assert (ctx.profile, ctx.settings.name, ctx.study.profile) == ("smoke", "smoke", "smoke")
    assert load_context(str(CONFIG), None).profile == "tiny"      # the config's profile
    monkeypatch.chdir(tmp_path)
    empty = load_context(None, None, required=False)
    assert empty.study is None and empty.settings is None and empty.profile is None
    with pytest.raises(config.ConfigError, match="cannot read config"):
        load_context(None, None, required=True)
    bad = tmp_path / "bad.yaml"
    cfg = yaml.safe_load(CONFIG.read_text())
    bad.write_text(yaml.safe_dump(cfg))
    with pytest.raises(config.ConfigError, match="no profile 'huge'"):
        load_context(str(bad), "huge")


def test_a_training_stage_without_a_config_is_one_error_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["augment", "--src", "a", "--out", "b"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: config.yaml") and "cannot read config" in err[0]


def test_job_resources_come_from_the_profile_and_default_to_one_thread():
    from socialnav_moe import config
    from socialnav_moe.settings import JobResources, profile_settings

    cfg = config.load(CONFIG)
    paper, tiny = profile_settings(cfg, "paper"), profile_settings(cfg, "tiny")
    block = cfg["profiles"]["paper"]["resources"]["sft"]
    assert paper.job("sft") == JobResources(**block)
    assert paper.job("sft").resources() == {"mem_mb": block["mem_mb"], "runtime": block["runtime"],
                                            "gpu": 1, "cpus_per_gpu": block["cpus_per_gpu"]}
    assert "gpu" not in paper.job("report").resources()
    assert tiny.job("sft") == JobResources() and tiny.job("sft").resources() == {}
    with pytest.raises(ValueError, match="unknown job group"):
        tiny.job("training")


def test_trainer_arguments_carry_accumulation_checkpointing_and_the_precision():
    """The stage settings reach TRL's arguments (SFT-style stages and RFT); on a CPU the
    precision is plain fp32 (no bf16 autocast, no TF32)."""
    from socialnav_moe import config
    from socialnav_moe.settings import profile_settings
    from socialnav_moe.train.rft.base import _common_kwargs
    from socialnav_moe.train.trainer import training_args
    from socialnav_moe.training_settings import RFTSettings, StageSettings

    args = training_args(StageSettings(epochs=1, lr=1e-3, batch_size=2, gradient_accumulation_steps=4,
                                       gradient_checkpointing=True), seed=0, output_dir="/tmp/x")
    assert args.gradient_accumulation_steps == 4 and args.activation_checkpointing
    assert args.activation_checkpointing_kwargs == {"use_reentrant": False}
    assert not args.bf16 and not args.tf32 and args.use_cpu
    rft = _common_kwargs(RFTSettings(epochs=1, lr=1e-5, batch_size=8, gradient_checkpointing=True),
                         0, "/tmp/x", None)
    assert rft["activation_checkpointing"] and rft["gradient_accumulation_steps"] == 1
    paper = profile_settings(config.load(CONFIG), "paper")
    assert all(s.gradient_checkpointing for s in (paper.align, paper.sft, paper.moeft, paper.rft))
    tiny = profile_settings(config.load(CONFIG), "tiny")
    assert not tiny.sft.gradient_checkpointing and tiny.sft.gradient_accumulation_steps == 1


def test_several_gpus_in_one_training_process_are_refused(monkeypatch):
    """No silent DataParallel: two visible GPUs without a distributed launcher stop the stage."""
    import torch

    from socialnav_moe.errors import InputError
    from socialnav_moe.train.trainer import check_one_gpu_per_process

    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    with pytest.raises(InputError, match="2 GPUs are visible to one training process"):
        check_one_gpu_per_process()
    monkeypatch.setenv("WORLD_SIZE", "2")          # one process per GPU: fine
    check_one_gpu_per_process()
