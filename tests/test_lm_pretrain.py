"""``pretrain-lm``: the tiny language model's own pretraining on the corpus dialogues, and
Step I starting from it (``align --lm``)."""

import dataclasses
import json

import pytest
import torch
from conftest import CONFIG

from socialnav_moe import cli, config
from socialnav_moe.data import synth
from socialnav_moe.errors import InputError
from socialnav_moe.settings import profile_settings
from socialnav_moe.train import align
from socialnav_moe.train.lm_pretrain import load_lm
from socialnav_moe.train.rows import corpus_dialogue_rows
from socialnav_moe.train.vision.tower import build_tower


def run_cli(*args) -> int:
    return cli.main([str(a) for a in args])


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("lm")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{root / 'mlflow.db'}")
        settings = profile_settings(config.load(CONFIG), "smoke")
        data, pre = root / "data", root / "pretrain"
        synth.generate(dataclasses.replace(settings.data, pretrain_scenes=48), data, pre, workers=1)
        assert run_cli("tokenizer", "--config", CONFIG, "--profile", "smoke", "--data", data,
                       "--corpus", pre, "--out", root / "tok") == 0
        runs = []
        for i in range(2):
            out = root / f"lm{i}"
            assert run_cli("pretrain-lm", "--config", CONFIG, "--profile", "smoke", "--slm", "phi",
                           "--tokenizer", root / "tok", "--corpus", pre, "--out", out, "--max-steps", 3) == 0
            runs.append(out)
        yield {"root": root, "pretrain": pre, "settings": settings, "lms": runs}


def test_rows_are_the_corpus_dialogues_text_only(env):
    rows = corpus_dialogue_rows(env["pretrain"], max_samples=5)
    lines = [json.loads(x) for x in (env["pretrain"] / "captions.jsonl").read_text().splitlines()[:5]]
    assert len(rows) == 5 and all("images" not in r for r in rows)
    for row, line in zip(rows, lines):
        assert [m["content"] for m in row["messages"]] == [t["value"].replace("<image>\n", "")
                                                           for t in line["conversations"]]
        assert [m["role"] for m in row["messages"]] == ["user", "assistant"] * 5


def test_a_bad_corpus_line_is_one_input_error(env, tmp_path):
    lines = (env["pretrain"] / "captions.jsonl").read_text().splitlines()
    bad = json.loads(lines[1])
    bad["conversations"] = bad["conversations"][1:]           # starts with an answer
    (tmp_path / "captions.jsonl").write_text("\n".join([lines[0], json.dumps(bad)]) + "\n")
    with pytest.raises(InputError, match="alternate human/gpt") as err:
        corpus_dialogue_rows(tmp_path)
    assert bad["id"] in str(err.value)


def test_pretraining_trains_deterministically_and_writes_safetensors(env):
    a, b = (load_lm(p) for p in env["lms"])
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert (env["lms"][0] / "model.safetensors").is_file()
    steps = (env["lms"][0] / "loss.csv").read_text().splitlines()[1:]
    assert len(steps) == 3
    from transformers import AutoTokenizer

    from socialnav_moe.model.build import build_lm

    fresh = build_lm("phi", env["settings"].model.sizes(), AutoTokenizer.from_pretrained(str(env["root"] / "tok")), 0)
    assert any(not torch.equal(x, y) for x, y in zip(a.state_dict().values(), fresh.state_dict().values()))


def test_align_starts_from_the_pretrained_lm(env, tmp_path):
    tower = build_tower("siglip", env["settings"].model.vision, seed=3)
    tower.save_pretrained(str(tmp_path / "pv" / "tower"))
    lm = load_lm(env["lms"][0])
    model, _ = align.build_tiny(env["settings"].model, "phi", "siglip", env["root"] / "tok", tmp_path / "pv", 0,
                                env["lms"][0])
    got = model.model.language_model.state_dict()
    assert all(torch.equal(got[k], v) for k, v in lm.model.state_dict().items())
    assert torch.equal(model.lm_head.weight, lm.lm_head.weight) and torch.equal(model.lm_head.bias, lm.lm_head.bias)
    with pytest.raises(InputError, match="language model is phi"):
        align.build_tiny(env["settings"].model, "qwen", "siglip", env["root"] / "tok", tmp_path / "pv", 0,
                         env["lms"][0])
    with pytest.raises(InputError, match="no pretrained language model"):
        align.build_tiny(env["settings"].model, "phi", "siglip", env["root"] / "tok", tmp_path / "pv", 0, tmp_path)


def test_profiles_without_pretrain_lm_refuse_it(env, tmp_path, capsys):
    assert run_cli("pretrain-lm", "--config", CONFIG, "--profile", "paper", "--slm", "phi", "--tokenizer",
                   env["root"] / "tok", "--corpus", env["pretrain"], "--out", tmp_path / "x") == 2
    assert "no train.pretrain_lm" in capsys.readouterr().err and not (tmp_path / "x").exists()



# ----------------------------------------------------------------------------- probe-lm
class ScriptedLM:
    """A stand-in causal LM whose greedy answer to each prompt is a given text (the probe's
    scoring is checked against answers whose actions are known)."""

    def __init__(self, tokenizer, answers):
        self.tokenizer, self.answers, self.prompts = tokenizer, list(answers), []

    def generate(self, input_ids, **kw):
        self.prompts.append(input_ids)
        answer = self.tokenizer(self.answers[len(self.prompts) - 1], add_special_tokens=False,
                                return_tensors="pt")["input_ids"]
        return torch.cat([input_ids, answer], dim=1)


def test_the_lm_probe_asks_the_action_after_the_annotated_answers(env):
    """Each prompt is the chat template over the dialogue up to the action question, the
    annotated answers before it, with the generation prompt."""
    from transformers import AutoTokenizer

    from socialnav_moe.data import snei
    from socialnav_moe.evaluate.lm_probe import probe

    tok = AutoTokenizer.from_pretrained(str(env["root"] / "tok"))
    recs = snei.load_dataset(env["root"] / "data" / "test.jsonl", env["root"] / "data" / "images")
    lm = ScriptedLM(tok, ["The robot should stop."] * len(recs))
    probe(lm, tok, recs, log=None)
    for rec, ids in zip(recs, lm.prompts):
        k = rec["meta"]["turn_kinds"].index("action")
        msgs = [{"role": "user" if t["from"] == "human" else "assistant",
                 "content": t["value"].replace("<image>\n", "")} for t in rec["conversations"][:2 * k + 1]]
        want = tok.apply_chat_template(msgs, add_generation_prompt=True, return_tensors="pt", return_dict=True)
        assert ids.tolist() == want["input_ids"].tolist()


def test_the_lm_probe_scores_the_parsed_action(env):
    """Answers that state each dialogue's annotated action score 1; one answer for all scores
    the share of dialogues with that action; an answer without an action scores 0."""
    from transformers import AutoTokenizer

    from socialnav_moe.data import snei
    from socialnav_moe.evaluate.lm_probe import probe

    tok = AutoTokenizer.from_pretrained(str(env["root"] / "tok"))
    recs = snei.load_dataset(env["root"] / "data" / "test.jsonl", env["root"] / "data" / "images")
    actions = [(r["meta"]["action"]["direction"], r["meta"]["action"]["speed"]) for r in recs]
    right = [f"The robot should {d} at a {s} speed." for d, s in actions]
    assert probe(ScriptedLM(tok, right), tok, recs, log=None)["action_accuracy"] == 1.0
    share = sum(a == actions[0] for a in actions) / len(actions)
    got = probe(ScriptedLM(tok, [right[0]] * len(recs)), tok, recs, log=None)
    assert got["action_accuracy"] == pytest.approx(share) and got["n"] == len(recs)
    assert probe(ScriptedLM(tok, ["I am not sure."] * len(recs)), tok, recs, log=None)["action_accuracy"] == 0.0


def test_probe_lm_cli_writes_its_json(env, tmp_path):
    out = tmp_path / "probe.json"
    assert run_cli("probe-lm", "--config", CONFIG, "--profile", "smoke", "--lm", env["lms"][0],
                   "--tokenizer", env["root"] / "tok", "--data", env["root"] / "data", "--out", out) == 0
    got = json.loads(out.read_text())
    assert got["n"] == len((env["root"] / "data" / "test.jsonl").read_text().splitlines())
    assert 0.0 <= got["action_accuracy"] <= got["direction_accuracy"] <= 1.0
