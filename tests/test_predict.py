"""Multi-turn inference (evaluate/predict.py) on smoke sizes: the cache-reusing greedy decoder
gives the text of re-encoding from scratch and of ``model.generate``; single-turn asks only
the action question; the action-turn timer; routing shares; the ``predict`` CLI and the
``quick-eval`` helpers that now run on it."""

import json
import time
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from socialnav_moe import cli, config  # noqa: E402
from socialnav_moe.data import snei, synth  # noqa: E402
from socialnav_moe.data.records import load_split, strip_image_token  # noqa: E402
from socialnav_moe.evaluate import predict as P  # noqa: E402
from socialnav_moe.model import decode as D  # noqa: E402
from socialnav_moe.settings import profile_settings  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")
CAPS = {"max_new_tokens": 6, "history_max_new_tokens": 10}


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """Smoke data, an untrained dense model and its 2-expert upcycled MoE twin (seconds)."""
    from socialnav_moe.model.build import build, make_processor
    from socialnav_moe.model.moe import upcycle
    from socialnav_moe.model.tokenizer import train_tokenizer
    from socialnav_moe.model.weights import save

    root = tmp_path_factory.mktemp("predict")
    settings = profile_settings(config.load(CONFIG), "smoke")
    synth.generate(settings.data, root / "data", None, workers=1)
    records = load_split(root / "data", "train")
    tok = train_tokenizer([c["value"] for r in records for c in r["conversations"]],
                          settings.model.text.vocab_size)
    model = build("phi", "siglip", settings.model.sizes(), tok, seed=0)
    processor = make_processor(tok, model.config)
    save(model, processor, root / "dense")
    upcycle(model, experts=2, top_k=1, seed=0)
    save(model, processor, root / "moe")
    return {"root": root, "data": root / "data", "dense": root / "dense", "moe": root / "moe",
            "test": load_split(root / "data", "test")}


@pytest.fixture(scope="module")
def moe(env):
    from socialnav_moe.model.weights import load

    return load(env["moe"])


def answers(rows):
    return [[t["answer"] for t in r["turns"]] for r in rows]


def hf_generate_dialogue(model, processor, record, image, caps):
    """Reference: every turn re-encoded from scratch and decoded by ``model.generate``."""
    tok = processor.tokenizer
    conv, out = [], []
    for kind, question, _ in P.dialogue_questions(record):
        conv.append({"role": "user", "content": question})
        inputs = processor.apply_chat_template([D.with_image(conv, image)], add_generation_prompt=True,
                                               tokenize=True, return_dict=True, return_tensors="pt")
        cap = caps["max_new_tokens"] if kind == "action" else caps["history_max_new_tokens"]
        with torch.no_grad():
            seq = model.generate(**inputs, do_sample=False, max_new_tokens=cap,
                                 pad_token_id=tok.pad_token_id, eos_token_id=tok.eos_token_id)
        text = tok.decode(seq[0, inputs["input_ids"].shape[1]:], skip_special_tokens=True).strip()
        out.append(text)
        conv.append({"role": "assistant", "content": text})
    return out


# ----------------------------------------------------------------------------- cache reuse
def test_cache_reuse_gives_the_text_of_reencoding(env, moe):
    model, processor = moe
    recs, images = env["test"], env["data"] / "images"
    cached = P.predict_records(model, processor, recs, images, batch_size=8, **CAPS)
    scratch = P.predict_records(model, processor, recs, images, batch_size=8, use_cache=False, **CAPS)
    one = P.predict_records(model, processor, recs[:3], images, batch_size=1, **CAPS)
    assert answers(cached) == answers(scratch)
    assert answers(one) == answers(cached[:3])
    imgs = P.load_images(recs[:2], images)
    assert answers(cached[:2]) == [hf_generate_dialogue(model, processor, r, im, CAPS)
                                   for r, im in zip(recs[:2], imgs)]
    assert all(len(r["turns"]) == len(snei.pairs(rec)) for r, rec in zip(cached, recs))


def test_next_turn_reuses_the_longest_cached_prefix(env, moe):
    """The second turn reuses the cached context (image included) up to the first token that
    differs from re-tokenizing the text (an untrained model's answer often re-tokenizes
    differently); only the rest is fed."""
    model, processor = moe
    rec = env["test"][0]
    (img,) = P.load_images([rec], env["data"] / "images")
    qs = P.dialogue_questions(rec)
    conv = [{"role": "user", "content": qs[0][1]}]
    first = D.generate_turn(model, processor, [conv], [img], None, 5)
    (prompt,), _ = D._encode(processor, [conv], [img])
    cached = first.rows[0]
    assert torch.equal(cached.ids[:len(prompt)], prompt)           # the prompt, then the answer
    assert all(k.shape[1] == len(cached.ids) for k in cached.keys + cached.values)
    conv += [{"role": "assistant", "content": first.answers[0]}, {"role": "user", "content": qs[1][1]}]
    (full,), _ = D._encode(processor, [conv], [img])
    kept = D._reuse(cached, full)
    n = len(kept.ids)
    assert n >= len(prompt) and torch.equal(kept.ids, full[:n])    # image and question reused
    assert n == len(cached.ids) or cached.ids[n] != full[n]         # the longest common prefix
    assert model.config.image_token_id not in full[n:].tolist()


def test_llava_rejects_pixel_values_on_a_cache_continuation(env, moe):
    """Why predict sends the image on the first turn only (transformers 5 re-prefills them)."""
    model, processor = moe
    rec = env["test"][0]
    (img,) = P.load_images([rec], env["data"] / "images")
    conv = [{"role": "user", "content": P.dialogue_questions(rec)[0][1]}]
    inputs = processor.apply_chat_template([D.with_image(conv, img)], add_generation_prompt=True,
                                           tokenize=True, return_dict=True, return_tensors="pt")
    with torch.no_grad():
        out = model.generate(**inputs, do_sample=False, max_new_tokens=3, return_dict_in_generate=True)
    conv += [{"role": "assistant", "content": "x"}, {"role": "user", "content": "y"}]
    again = processor.apply_chat_template([D.with_image(conv, img)], add_generation_prompt=True,
                                          tokenize=True, return_dict=True, return_tensors="pt")
    with pytest.raises(ValueError, match="Image features and image tokens do not match"), torch.no_grad():
        model.generate(**again, cache=out.cache, do_sample=False, max_new_tokens=2)


# ----------------------------------------------------------------------------- protocol
def test_single_turn_asks_the_action_question_alone(env, moe):
    model, processor = moe
    recs = env["test"][:3]
    rows = P.predict_records(model, processor, recs, env["data"] / "images", turns="single", **CAPS)
    for row, rec in zip(rows, recs):
        q, a = snei.action_turn(rec)
        assert [t["kind"] for t in row["turns"]] == ["action"]
        assert row["question"] == strip_image_token(q) and row["reference"] == a
        assert row["prediction"] == row["turns"][0]["answer"]


class FakeTurns:
    """A stand-in for ``generate_turn``: slow on every turn but the action turn."""

    def __init__(self, slow=0.05, fast=0.005):
        self.slow, self.fast, self.calls = slow, fast, []

    def __call__(self, model, processor, conversations, images, cached, max_new_tokens):
        question = conversations[0][-1]["content"]
        action = question == self.action_question
        self.calls.append(action)
        t0 = time.perf_counter()
        time.sleep(self.fast if action else self.slow)
        return D.Turn(["stop"] * len(conversations), [None] * len(conversations), None,
                      time.perf_counter() - t0)


def test_fps_timer_covers_only_the_action_turn(env):
    recs = env["test"][:1]
    fake = FakeTurns()
    fake.action_question = strip_image_token(snei.action_turn(recs[0])[0])
    rows = P.predict_records(None, None, recs, env["data"] / "images", turn_fn=fake)
    assert len(fake.calls) == len(snei.pairs(recs[0])) and sum(fake.calls) == 1
    assert fake.fast <= rows[0]["seconds"] < fake.slow       # the slow turns are not timed
    batch = P.predict_records(None, None, env["test"][:4], env["data"] / "images", turn_fn=fake,
                              turns="single")
    assert all(r["seconds"] < fake.slow / 4 for r in batch)   # a batch's time split over its rows


def test_frame_latency_times_action_turns_one_at_a_time_after_a_warm_up(env):
    recs = env["test"][:2]
    fake = FakeTurns()
    fake.action_question = strip_image_token(snei.action_turn(recs[0])[0])
    latency = P.frame_latency(None, None, recs[:1], env["data"] / "images", frames=3, warmup=1,
                              turn_fn=fake)
    upto = snei.action_pair_index(recs[0]) + 1            # turns asked, up to the action turn
    assert len(fake.calls) == 4 * upto and sum(fake.calls) == 4
    assert latency["frames"] == 3 and latency["batch_size"] == 1
    assert fake.fast <= latency["seconds_mean"] < fake.slow
    assert latency["fps"] == pytest.approx(1 / latency["seconds_mean"])
    assert P.frame_latency(None, None, recs, env["data"] / "images", frames=0) is None


def test_routing_shares_per_turn_kind(env, moe):
    model, processor = moe
    rows = P.predict_records(model, processor, env["test"][:2], env["data"] / "images", **CAPS)
    kinds = env["test"][0]["meta"]["turn_kinds"]
    for row in rows:
        assert set(row["routing"]) == set(kinds)
        for shares in row["routing"].values():
            assert len(shares) == 2 and sum(shares) == pytest.approx(1.0, abs=1e-5)
        layers = row["routing_layers"]                      # token counts per MoE layer and expert
        assert len({sum(layer) for layer in layers}) == 1 and all(len(layer) == 2 for layer in layers)
    from socialnav_moe.model.weights import load

    dense, proc = load(env["dense"])
    (row,) = P.predict_records(dense, proc, env["test"][:1], env["data"] / "images", **CAPS)
    assert "routing" not in row


# ----------------------------------------------------------------------------- CLI, quick
def test_predict_cli_writes_one_row_per_record(env, tmp_path):
    out = tmp_path / "predictions.jsonl"
    assert cli.main(["predict", "--model", str(env["moe"]), "--data", str(env["data"]),
                     "--max-new-tokens", "4", "--history-max-new-tokens", "4", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["id"] for r in rows] == [r["id"] for r in env["test"]]
    for row in rows:
        assert {"id", "image", "question", "reference", "prediction", "turns", "seconds",
                "routing", "meta", "system"} <= row.keys()
        assert all(t.keys() == {"kind", "question", "answer", "reference"} for t in row["turns"])
    system = rows[0]["system"]
    assert system["params_active"] < system["params_total"] and system["cache"] is True
    assert {"platform", "processor", "torch_threads", "device"} <= system["hardware"].keys()
    assert system["frame_latency"]["frames"] == 8 and system["frame_latency"]["fps"] > 0
    assert system["moe"]["expert_divergence"] and all(d >= 0 for d in system["moe"]["expert_divergence"])


def test_predict_cli_bad_data_is_one_error_line(env, tmp_path, capsys):
    bad = tmp_path / "bad"
    (bad / "images").mkdir(parents=True)
    (bad / "test.jsonl").write_text('{"id": "x", "image": "missing.png", "conversations": []}\n')
    out = tmp_path / "p.jsonl"
    assert cli.main(["predict", "--model", str(env["moe"]), "--data", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "test.jsonl:x" in err[0]
    assert not out.exists()


