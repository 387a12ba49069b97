"""RFT stage (train/rft/stage.py) on smoke sizes: trainer configuration (GRPO token-level vs GSPO
sequence-level ratios), prompts, reward adapter, DPO pairs, a short run that raises the mean
reward on its training prompts, and the CLI handler (outputs, determinism)."""

import argparse
import copy
import dataclasses
import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("trl")

from socialnav_moe import config  # noqa: E402
from socialnav_moe.context import load_context  # noqa: E402
from socialnav_moe.data import snei, synth  # noqa: E402
from socialnav_moe.data.records import load_split, strip_image_token  # noqa: E402
from socialnav_moe.settings import MetricSettings, profile_settings  # noqa: E402
from socialnav_moe.train import common  # noqa: E402
from socialnav_moe.train.rft.adapters import RewardAdapter  # noqa: E402
from socialnav_moe.train.rft.base import rft_prompts, select_prompts  # noqa: E402
from socialnav_moe.train.rft.dpo import build_dpo_pairs  # noqa: E402
from socialnav_moe.train.rft.generate import mean_rewards  # noqa: E402
from socialnav_moe.train.rft.grpo import grpo_config, train_grpo  # noqa: E402
from socialnav_moe.train.rft.rewards import character_reward, hard_reward, normalize  # noqa: E402
from socialnav_moe.train.rft.stage import main, reward_spread_share  # noqa: E402
from socialnav_moe.training_settings import StageSettings  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")


@pytest.fixture(scope="module")
def cfg():
    return config.load(CONFIG)


# ----------------------------------------------------------------------------- trainer config
def _grpo(settings, **kw):
    """RFT settings with some of the GRPO group's fields replaced."""
    return dataclasses.replace(settings, grpo=dataclasses.replace(settings.grpo, **kw))


@pytest.mark.parametrize("method, level", [("gspo", "sequence"), ("grpo", "token")])
def test_grpo_config_importance_level(cfg, method, level, tmp_path):
    settings = profile_settings(cfg, "paper").rft
    args = grpo_config(method, settings, seed=3, output_dir=tmp_path)
    assert args.importance_sampling_level == level
    assert args.loss_type == "grpo"           # one clipped term per response (eq. 2)
    assert args.beta > 0                      # the KL term of eq. 2 (TRL's default is 0)
    assert args.num_generations == 8         # the paper's group size
    assert args.learning_rate == pytest.approx(2e-6) and args.num_train_epochs == 3  # Sec. IV-A
    assert args.scale_rewards == "group"      # eq. 4
    assert args.generation_batch_size % args.num_generations == 0
    assert args.seed == 3
    assert args.report_to == [] or args.report_to == "none"
    if method == "gspo":
        assert args.epsilon == args.epsilon_high == settings.grpo.epsilon_gspo  # eq. 2: (1-e, 1+e)
    else:
        assert args.epsilon == args.epsilon_high == settings.grpo.epsilon_grpo


def test_asymmetric_gspo_clip_and_kl_bias_correction_are_settings(cfg, tmp_path):
    settings = _grpo(profile_settings(cfg, "paper").rft, epsilon_high_gspo=4e-4, kl_bias_correction=True)
    args = grpo_config("gspo", settings, output_dir=tmp_path)
    assert (args.epsilon, args.epsilon_high, args.use_bias_correction_kl) == (3e-4, 4e-4, True)
    assert grpo_config("gspo", profile_settings(cfg, "paper").rft, output_dir=tmp_path).use_bias_correction_kl \
        is False                                  # eq. 5 as the paper writes it: plain k3


def test_grpo_config_rejects_zero_beta_and_a_method_without_groups(cfg, tmp_path):
    """(A batch that is no multiple of the group size is refused with the config:
    tests/test_config.py::test_rft_step_rules_are_checked_with_the_config.)"""
    settings = profile_settings(cfg, "smoke").rft
    with pytest.raises(ValueError, match="beta"):
        grpo_config("gspo", _grpo(settings, beta=0.0), output_dir=tmp_path)
    with pytest.raises(ValueError):
        grpo_config("dpo", settings, output_dir=tmp_path)


def test_every_profile_has_rft_and_ssr_settings(cfg):
    for profile in ("smoke", "tiny", "paper"):
        s = profile_settings(cfg, profile).rft
        assert s.grpo.num_generations == 8 and s.grpo.beta > 0
        assert s.batch_size % s.grpo.num_generations == 0
        assert profile_settings(cfg, profile).metrics.ssr_layers >= 1
    assert profile_settings(cfg, "paper").metrics == MetricSettings("bert-base-uncased", 9)


# ----------------------------------------------------------------------------- data
@pytest.fixture(scope="module")
def env(tmp_path_factory, cfg):
    root = tmp_path_factory.mktemp("rft")
    settings = profile_settings(cfg, "smoke")
    data = root / "data"
    synth.generate(settings.data, data, None, workers=1)
    records = load_split(data, "train", settings.action_regex)
    return {"root": root, "data": data, "records": records, "settings": settings}


def test_prompts_multi_carry_ground_truth_history(env):
    rec = env["records"][0]
    pairs, k = snei.pairs(rec), snei.action_pair_index(rec)
    (row,) = rft_prompts([rec], "multi")
    msgs = row["prompt"]
    assert len(msgs) == 2 * k + 1 and msgs[-1]["role"] == "user"
    for i, (q, a) in enumerate(pairs[:k]):
        assert msgs[2 * i] == {"role": "user", "content": strip_image_token(q)}
        assert msgs[2 * i + 1] == {"role": "assistant", "content": a}  # the annotated answer
    assert msgs[-1]["content"] == strip_image_token(pairs[k][0])
    assert row["reference"] == pairs[k][1]
    assert all("<image>" not in m["content"] for m in msgs)


def test_prompts_single_hold_only_the_action_question(env):
    rows = rft_prompts(env["records"][:3], "single", env["data"] / "images")
    for rec, row in zip(env["records"], rows):
        q, a = snei.action_turn(rec)
        assert row["prompt"] == [{"role": "user", "content": strip_image_token(q)}]
        assert row["reference"] == a
        assert len(row["images"]) == 1 and row["images"][0].mode == "RGB"
    with pytest.raises(ValueError):
        rft_prompts(env["records"][:1], "both")


def test_select_prompts_is_a_fixed_subset(env):
    rows = rft_prompts(env["records"], "single")
    a, b = select_prompts(rows, 5, seed=1), select_prompts(rows, 5, seed=1)
    assert [r["id"] for r in a] == [r["id"] for r in b] and len(a) == 5
    assert select_prompts(rows, None) == rows


# ----------------------------------------------------------------------------- rewards
REF = "The robot should make a slight right turn at a slow speed."
OUTS = [REF, "the robot should make a slight right turn, at a slow speed", "Stop.", ""]


def test_reward_spread_share():
    log = [{"loss": 1.0}, {"frac_reward_zero_std": 0.25}, {"frac_reward_zero_std": 0.75}]
    assert reward_spread_share(log) == 0.5 and reward_spread_share([{"loss": 1.0}]) is None


def test_reward_adapter_matches_the_reward_functions():
    conv = [[{"role": "assistant", "content": y}] for y in OUTS]
    for name, fn in (("hard", hard_reward), ("char", character_reward)):
        adapter = RewardAdapter(name)
        assert adapter.__name__ == f"{name}_reward"
        got = adapter(prompts=[[{"role": "user", "content": "q"}]] * 4, completions=conv,
                      reference=[REF] * 4, trainer_state=None)
        assert got == fn(OUTS, [REF] * 4)
        assert adapter(prompts=None, completions=OUTS, reference=[REF] * 4) == got  # plain strings
    assert RewardAdapter("hard")(completions=conv, reference=[REF] * 4) == [1.0, 1.0, 0.0, 0.0]
    with pytest.raises(ValueError):
        RewardAdapter("bleu")
    with pytest.raises(ValueError, match="reference"):
        RewardAdapter("char")(completions=conv)


def test_ssr_adapter_and_cached_scorer_match_bertscore():
    from socialnav_moe.scoring.bertscore import get_scorer

    plain = get_scorer("minilm", 6).score(OUTS * 2, [REF] * 8).f1
    adapter = RewardAdapter("ssr")
    got = adapter(completions=[[{"role": "assistant", "content": y}] for y in OUTS * 2], reference=[REF] * 8)
    assert got == pytest.approx(plain, abs=1e-5)
    assert got[0] == pytest.approx(1.0, abs=1e-4) and got[3] == 0.0
    again = adapter(completions=OUTS, reference=[REF] * 4)  # from the cache
    assert again == pytest.approx(plain[:4], abs=1e-5)


# ----------------------------------------------------------------------------- DPO pairs
def test_dpo_pairs_never_chosen_equals_rejected_and_skip_all_correct():
    refs = ["Turn left slowly.", "Stop.", "Move forward at a moderate speed."]
    prompts = [{"prompt": [{"role": "user", "content": f"q{i}"}], "reference": r, "images": [None]}
               for i, r in enumerate(refs)]
    samples = {
        0: ["turn left slowly", "Turn left, slowly!", "Go right fast.", "xyz"],  # worst: "xyz"
        1: ["stop", "Stop.", "STOP", " stop . "],                                 # all correct: skipped
        2: ["Move forward at a moderate speed.", "Move forward at a moderate pace.", "Move forward.",
            "move forward at a moderate speed"],
    }

    def sampler(rows, n):
        return [samples[int(r["prompt"][0]["content"][1:])][:n] for r in rows]

    pairs, stats = build_dpo_pairs(None, None, prompts, refs, 4, character_reward, sampler=sampler)
    assert (stats["built"], stats["skipped"], stats["samples"]) == (2, 1, 12)
    for p in pairs:
        chosen, rejected = p["chosen"][0]["content"], p["rejected"][0]["content"]
        assert normalize(chosen) != normalize(rejected)
        assert p["chosen"][0]["role"] == p["rejected"][0]["role"] == "assistant"
        assert chosen in refs and "reference" not in p and p["images"] == [None]
    assert pairs[0]["rejected"][0]["content"] == "xyz"
    # among the wrong samples of prompt 2, the lowest character reward is "Move forward."
    wrong = ["Move forward at a moderate pace.", "Move forward."]
    scores = character_reward(wrong, [refs[2]] * 2)
    assert pairs[1]["rejected"][0]["content"] == wrong[scores.index(min(scores))]


# ----------------------------------------------------------------------------- training
@pytest.fixture(scope="module")
def sft_model(env, cfg):
    """A smoke-size model built here and fine-tuned briefly on the action turns (no alignment)."""
    from socialnav_moe.model.build import build, make_processor
    from socialnav_moe.model.tokenizer import train_tokenizer
    from socialnav_moe.model.weights import save

    settings = env["settings"]
    texts = [c["value"] for r in env["records"] for c in r["conversations"]]
    tok = train_tokenizer(texts, settings.model.text.vocab_size)
    model = build("phi", "siglip", settings.model.sizes(), tok, seed=0)
    processor = make_processor(tok, model.config)
    rows = rft_prompts(env["records"], "single", env["data"] / "images")
    sft_rows = [{"messages": r["prompt"] + [{"role": "assistant", "content": r["reference"]}],
                 "images": r["images"]} for r in rows]
    common.train(model, processor, sft_rows, StageSettings(epochs=8, lr=3e-3, batch_size=8), seed=0)
    out = env["root"] / "sft"
    save(model, processor, out)
    return out


def test_short_gspo_run_raises_the_mean_reward(env, sft_model):
    from socialnav_moe.model.weights import load

    model, processor = load(sft_model)
    rows = select_prompts(rft_prompts(env["records"], "single", env["data"] / "images"), 2, 0)
    reward = RewardAdapter("ssr")
    settings = _grpo(dataclasses.replace(env["settings"].rft, lr=2e-3, epochs=8, batch_size=8, eval_samples=16),
                     max_completion_length=16, steps_per_generation=2)
    before = mean_rewards(model, processor, rows, reward, {"ssr": reward}, settings, seed=123)
    out = train_grpo(model, processor, rows, "gspo", reward, settings, seed=0)
    after = mean_rewards(model, processor, rows, reward, {"ssr": reward}, settings, seed=123)
    assert out["steps"] == 16
    logged = [l for l in out["log"] if "reward" in l]
    assert logged and all({"reward_std", "kl", "clip_ratio/region_mean", "completions/mean_length"} <= l.keys()
                          for l in logged)
    assert any(l["clip_ratio/region_mean"] > 0 for l in out["log"] if "clip_ratio/region_mean" in l)
    assert after["sampled"]["ssr"] > before["sampled"]["ssr"] + 0.05, (before["sampled"], after["sampled"])
    assert set(out["times"]) == {"generation", "reward", "rollout_forwards", "update"}


def test_gradient_checkpointing_gives_the_same_gspo_update(env, sft_model):
    """RFT with gradient checkpointing (the paper profile's setting) trains the same weights as
    without, on CPU: the recomputed forward is the same forward."""
    import torch

    from socialnav_moe.model.weights import load

    rows = select_prompts(rft_prompts(env["records"], "single", env["data"] / "images"), 2, 0)
    weights = []
    for gc in (False, True):
        model, processor = load(sft_model)
        settings = _grpo(dataclasses.replace(env["settings"].rft, lr=2e-3, epochs=1, batch_size=8,
                                             gradient_checkpointing=gc), max_completion_length=8, steps_per_generation=2)
        train_grpo(model, processor, rows, "gspo", RewardAdapter("char"), settings, seed=0)
        assert model.is_gradient_checkpointing == gc     # the trainer did switch it on
        weights.append({k: v.detach().clone() for k, v in model.state_dict().items()})
    plain, checkpointed = weights
    moved = [k for k in plain if not torch.equal(plain[k], load(sft_model)[0].state_dict()[k])]
    assert moved, "the run changed no weight"
    for k in plain:
        assert torch.allclose(plain[k], checkpointed[k], atol=1e-5), k


@pytest.fixture(scope="module")
def small_config(env, cfg):
    """config.yaml with a smaller smoke RFT block (2 prompts, short answers), for the CLI runs."""
    import yaml

    small = copy.deepcopy(cfg)
    small["profiles"]["smoke"]["train"]["rft"].update(max_prompts=2, eval_samples=1, max_completion_length=12)
    path = env["root"] / "config.yaml"
    path.write_text(yaml.safe_dump(small), encoding="utf-8")
    return str(path)


def run_rft(args):
    """The rft handler as the CLI calls it (with the context of its config and profile)."""
    return main(args, load_context(args.config, args.profile))


def _cli_args(env, sft_model, out, method="gspo", reward="ssr", seed=0, steps=2, config_file=CONFIG):
    return argparse.Namespace(config=config_file, profile="smoke", init=str(sft_model), data=str(env["data"]),
                              turns="multi", method=method, reward=reward, vision_frozen="true",
                              seed=seed, out=str(out), recipe="test/rft", max_steps=steps)


@pytest.fixture(scope="module")
def mlflow_store(env):
    uri = f"sqlite:///{env['root'] / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        yield uri


def test_cli_gspo_writes_model_and_report_deterministically(env, sft_model, small_config, mlflow_store):
    import mlflow

    from socialnav_moe.model.weights import load

    outs = [env["root"] / f"cli{i}" for i in range(2)]
    keep = outs[1] / "moe-e2k1" / "keep.txt"   # a later stage's output beside model/ and rft.json
    keep.parent.mkdir(parents=True)
    keep.write_text("x")
    for out in outs:
        assert run_rft(_cli_args(env, sft_model, out, config_file=small_config)) == 0
    reports = [json.loads((o / "rft.json").read_text()) for o in outs]
    r = reports[0]
    assert (r["method"], r["reward"], r["steps"], r["rft"]) == ("gspo", "ssr", 2, "gspo-ssr")
    assert {"start", "data", "generation", "reward", "update", "save", "total"} <= r["seconds"].keys()
    assert {"hard", "char", "ssr"} == r["reward_before"]["greedy"].keys() == r["reward_after"]["greedy"].keys()
    assert "ssr" in r["reward_before"]["sampled"]
    zero = [e["frac_reward_zero_std"] for e in r["log"] if "frac_reward_zero_std" in e]
    assert zero and r["groups_with_reward_spread"] == pytest.approx(1 - sum(zero) / len(zero))
    for key in ("reward_before", "reward_after"):
        assert reports[0][key] == reports[1][key]   # same seed, same numbers
    a, b = load(outs[0] / "model")[0].state_dict(), load(outs[1] / "model")[0].state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    init = load(sft_model)[0].state_dict()
    assert any(not torch.equal(a[k], init[k]) for k in a)          # it trained ...
    vt = [k for k in a if ".vision_tower." in k]
    assert vt and all(torch.equal(a[k], init[k]) for k in vt)      # ... with the tower frozen
    assert keep.read_text() == "x"                                 # OUT is not replaced
    assert sorted(p.name for p in outs[0].iterdir()) == ["model", "rft.json"]  # no temporary left
    mlflow.set_tracking_uri(mlflow_store)
    runs = mlflow.search_runs(search_all_experiments=True, filter_string="tags.rule = 'rft'")
    assert len(runs) >= 2
    client = mlflow.tracking.MlflowClient()
    hist = client.get_metric_history(runs.iloc[0]["run_id"], "reward")
    assert len(hist) >= 1 and client.get_metric_history(runs.iloc[0]["run_id"], "kl")


def test_the_training_reward_never_scores_a_held_out_text(env, sft_model, small_config, mlflow_store,
                                                         monkeypatch):
    """The before/after evaluation on the test prompts has its own SSR cache: a cached embedding
    equals the scorer's up to float noise, and sharing it made training depend on the test split."""
    from socialnav_moe.train.rft import stage

    seen = {}

    def fake_train(model, processor, rows, method, reward, settings, seed, **kw):
        seen["cached"] = list(reward.kwargs["scorer"].cache)
        return {"steps": 0, "times": {}, "cpu": {}, "log": []}

    monkeypatch.setattr(stage, "train_grpo", fake_train)
    out = env["root"] / "held-out"
    assert run_rft(_cli_args(env, sft_model, out, config_file=small_config)) == 0
    assert seen["cached"] == []
    report = json.loads((out / "rft.json").read_text())
    assert report["eval_prompts"] > 0 and "ssr" in report["reward_before"]["sampled"]


def test_cli_dpo_reports_pairs(env, sft_model, small_config, mlflow_store):
    out = env["root"] / "dpo"
    assert run_rft(_cli_args(env, sft_model, out, method="dpo", reward=None, steps=1,
                              config_file=small_config)) == 0
    r = json.loads((out / "rft.json").read_text())
    assert r["method"] == "dpo" and r["reward"] is None and r["steps"] == 1
    assert r["dpo_pairs"]["built"] + r["dpo_pairs"]["skipped"] == r["prompts"]
    assert (out / "model" / "config.json").is_file()


def test_cli_rejects_bad_method_reward_combinations(env, sft_model):
    from socialnav_moe.errors import InputError

    with pytest.raises(InputError):
        run_rft(_cli_args(env, sft_model, env["root"] / "bad", method="dpo", reward="ssr"))
    with pytest.raises(InputError):
        run_rft(_cli_args(env, sft_model, env["root"] / "bad", method="grpo", reward=None))
    assert not (env["root"] / "bad").exists()
