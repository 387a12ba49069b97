import copy

import pytest

from socialnav_moe import config as C


@pytest.fixture(scope="module")
def cfg():
    return C.load("config.yaml")


def test_repo_config_is_valid_and_has_every_table(cfg):
    assert set(cfg["ablations"]) == {f"table{i}_{n}" for i, n in [
        (1, "efficiency"), (2, "accuracy"), (3, "slm"), (4, "topk"), (5, "vision"),
        (6, "vision_training"), (7, "rft"), (8, "reward"), (9, "turns")]}


def test_table_keys_match_paper_results(cfg):
    from importlib import resources

    import yaml
    paper = yaml.safe_load(resources.files("socialnav_moe").joinpath("paper_results.yaml").read_text())
    tables = {k for k in paper if k.startswith("table")}
    assert tables == set(cfg["ablations"])


def test_unknown_key_is_named(cfg):
    bad = copy.deepcopy(cfg)
    bad["profiles"]["tiny"]["data"]["n_trian"] = 3
    with pytest.raises(C.ConfigError) as err:
        C.validate(bad)
    assert "profiles.tiny.data" in str(err.value)


def test_bad_value_is_named(cfg):
    bad = copy.deepcopy(cfg)
    bad["ablations"]["table7_rft"][0]["rft"] = "ppo-ssr"
    with pytest.raises(C.ConfigError) as err:
        C.validate(bad)
    assert "ablations.table7_rft.0.rft" in str(err.value)


def test_top_k_above_experts_is_rejected(cfg):
    bad = copy.deepcopy(cfg)
    bad["ablations"]["table4_topk"].append({"moe": {"experts": 2, "top_k": 3}})
    with pytest.raises(C.ConfigError, match="top_k 3 > experts 2"):
        C.validate(bad)


@pytest.mark.parametrize("group, job, problem", [
    ("evaluate", {"gpu": 2, "launcher": "workflow/accelerate/ddp.yaml"}, "only the training stages"),
    ("sft", {"gpu": 4}, "needs a launcher"),
])
def test_several_gpus_only_for_training_stages_with_a_launcher(cfg, group, job, problem):
    bad = copy.deepcopy(cfg)
    bad["profiles"]["paper"]["resources"][group] = job
    with pytest.raises(C.ConfigError, match=problem) as err:
        C.validate(bad)
    assert f"profiles.paper.resources.{group}" in str(err.value)
    bad["profiles"]["paper"]["resources"]["sft"] = {"gpu": 8, "launcher": "workflow/accelerate/zero2.yaml"}
    bad["profiles"]["paper"]["resources"].pop("evaluate")
    C.validate(bad)


@pytest.mark.parametrize("change, problem", [
    ({"checkpoint_steps": 101}, "checkpoint_steps 101 must be a multiple of steps_per_generation 4"),
    ({"batch_size": 12}, "batch_size 12 must be a multiple of num_generations 8"),
])
def test_rft_step_rules_are_checked_with_the_config(cfg, change, problem):
    """Refused when the config loads, not after a job has loaded its model (paper: G 8, 4 steps
    per rollout batch, a checkpoint every 100 steps)."""
    bad = copy.deepcopy(cfg)
    bad["profiles"]["paper"]["train"]["rft"].update(change)
    with pytest.raises(C.ConfigError, match=problem) as err:
        C.validate(bad)
    assert "profiles.paper.train.rft" in str(err.value)
    bad["profiles"]["paper"]["train"]["rft"].update(checkpoint_steps=104, batch_size=16)
    C.validate(bad)


def test_recipes_share_prefixes(cfg):
    recipes = C.all_recipes(cfg)
    assert len(recipes) == len(set(recipes)) == 22
    final = C.final_recipe(cfg)
    assert str(C.run_dir("tiny", final, 0)) == (
        "results/tiny/phi-siglip/frozen-multi-augmented/seed0/sft/gspo-ssr/moe-e4k1")
    t4 = C.table_recipes(cfg)["table4_topk"]
    assert {r.rft for r in t4} == {"none"} and len({r.moe_slug for r in t4}) == 10


def test_stage_tags_and_wildcards(cfg):
    """Each stage's recipe tag (MLflow, metrics.json) is the one before it plus a part, and the
    rules' wildcards give the same recipe and tags."""
    final = C.final_recipe(cfg)
    assert (final.backbone, final.sft_tag, final.rft_tag, final.slug, final.align_eval_tag) == (
        "phi-siglip", "phi-siglip/frozen-multi-augmented", "phi-siglip/frozen-multi-augmented/gspo-ssr",
        "phi-siglip/frozen-multi-augmented/gspo-ssr/moe-e4k1", "phi-siglip/align")

    class W:  # a rule's wildcards: attributes, strings
        def __init__(self, **kw):
            self.__dict__.update({k: str(v) for k, v in kw.items()})

    for r in C.all_recipes(cfg):
        w = dict(slm=r.slm, vision=r.vision, frozen="frozen" if r.vision_frozen else "trained",
                 turns=r.turns, dataset=r.dataset)
        assert C.Recipe.from_wildcards(W(**w, rft=r.rft, experts=r.experts, top_k=r.top_k)) == r
        assert C.Recipe.from_wildcards(W(**w)).sft_tag == r.sft_tag            # the SFT rule
        assert C.Recipe.from_wildcards(W(**w, rft=r.rft)).rft_tag == r.rft_tag  # the RFT rule
        assert C.Recipe.from_wildcards(W(slm=r.slm, vision=r.vision)).align_eval_tag == r.align_eval_tag
    with pytest.raises(ValueError, match="frozen"):
        C.Recipe.from_wildcards(W(slm="phi", vision="clip", frozen="yes"))


@pytest.mark.parametrize("value, parsed", [
    ("none", ("none", None)), ("dpo", ("dpo", None)), ("gspo-ssr", ("gspo", "ssr")),
    ({"method": "grpo", "reward": "hard"}, ("grpo", "hard"))])
def test_parse_rft(value, parsed):
    assert C.parse_rft(value) == parsed


@pytest.mark.parametrize("value", ["gspo", "dpo-ssr", {"method": "grpo"}])
def test_parse_rft_rejects(value):
    with pytest.raises(ValueError):
        C.parse_rft(value)
