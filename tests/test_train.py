"""Training stages on smoke sizes: loss mask, sample layout, what each stage trains, determinism,
MoE round trip, MLflow runs. Everything runs in this process (the CLI
handlers are called through ``cli.main``), a few optimiser steps each."""

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("trl")

from conftest import smoke_align  # noqa: E402

from socialnav_moe import cli, config  # noqa: E402
from socialnav_moe.data import snei  # noqa: E402
from socialnav_moe.data.records import action_prompt, load_split  # noqa: E402
from socialnav_moe.evaluate.actions import parse_action  # noqa: E402
from socialnav_moe.model.moe import (  # noqa: E402
    MoEBlock,
    moe_blocks,
    upcycle,  # noqa: E402
)
from socialnav_moe.model.weights import load, save  # noqa: E402
from socialnav_moe.settings import profile_settings  # noqa: E402
from socialnav_moe.train import common  # noqa: E402
from socialnav_moe.train.rows import caption_rows, dialogue_rows, row_length, to_dataset  # noqa: E402
from socialnav_moe.train.trainer import plain_causal_lm_loss, trainer_class, training_args  # noqa: E402
from socialnav_moe.train.vision.tower import IMAGE_MEAN_STD, build_tower, normalize_images  # noqa: E402
from socialnav_moe.training_settings import StageSettings  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")


def run_cli(*args) -> int:
    return cli.main([str(a) for a in args])


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    old = os.environ.get("MLFLOW_TRACKING_URI")
    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{root / 'mlflow.db'}"
    yield smoke_align(root)
    if old is None:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    else:
        os.environ["MLFLOW_TRACKING_URI"] = old


def sft(env, out, frozen="true", seed=0, turns="multi", steps=3):
    assert run_cli("sft", "--config", CONFIG, "--profile", "smoke", "--init", env["align"],
                   "--data", env["data"], "--turns", turns, "--vision-frozen", frozen,
                   "--seed", seed, "--out", out, "--max-steps", steps, "--recipe", "test") == 0
    return load(out)[0]


@pytest.fixture(scope="module")
def sft_frozen(env):
    out = env["root"] / "sft_frozen"
    return out, sft(env, out)


def state(model):
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def part(st, prefix):
    return {k: v for k, v in st.items() if k.startswith(prefix)}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def records(env, split="train"):
    return load_split(env["data"], split)


def collate(processor, rows):
    from trl.trainer.sft_trainer import DataCollatorForVisionLanguageModeling

    ds = to_dataset(rows)
    col = DataCollatorForVisionLanguageModeling(processor=processor, assistant_only_loss=True)
    return col([ds[i] for i in range(len(rows))])


def mlflow_runs(rule):
    import mlflow

    mlflow.set_tracking_uri(os.environ["MLFLOW_TRACKING_URI"])
    runs = mlflow.search_runs(experiment_names=["socialnav-moe-smoke"])
    return runs[runs["tags.rule"] == rule]


def loss_history(run_id):
    import mlflow

    return [m.value for m in mlflow.tracking.MlflowClient().get_metric_history(run_id, "loss")]


# ----------------------------------------------------------------------------- samples
def test_loss_mask_covers_assistant_answers_only(env):
    _, processor = load(env["align"])
    recs = records(env)[:2]
    rows = dialogue_rows(recs, env["data"] / "images", "multi")
    batch = collate(processor, rows)
    tok = processor.tokenizer
    for i, rec in enumerate(recs):
        labels = batch["labels"][i]
        assert tok.decode(labels[labels != -100]) == "".join(a + "</s>" for _, a in snei.pairs(rec))
        # the image tokens and every question are outside the loss
        ids = batch["input_ids"][i]
        assert (labels[ids == tok.convert_tokens_to_ids("<image>")] == -100).all()
    assert batch["pixel_values"].shape[0] == 2


def test_cpu_loss_equals_trl_fused_head_and_a_hand_computation(env, tmp_path):
    model, processor = load(env["align"])
    rows = dialogue_rows(records(env)[:3], env["data"] / "images", "multi")
    batch = collate(processor, rows)
    args = training_args(profile_settings(config.load(CONFIG), "smoke").sft, 0,
                                tmp_path, max_steps=1)
    trainer = trainer_class()(model=model, args=args, train_dataset=to_dataset(rows),
                                     processing_class=processor)
    model.eval()
    with torch.no_grad():
        plain = plain_causal_lm_loss(trainer, model, dict(batch))
        fused = super(type(trainer), trainer).compute_loss(model, dict(batch))
        logits = model(**{k: v for k, v in batch.items() if k != "labels"}).logits
    labels = batch["labels"][:, 1:]
    keep = labels != -100
    logp = torch.log_softmax(logits[:, :-1].double(), -1).gather(-1, labels.clamp(min=0)[..., None])[..., 0]
    hand = -(logp * keep).sum() / keep.sum()
    assert float(plain) == pytest.approx(float(hand), rel=1e-5)
    assert float(plain) == pytest.approx(float(fused), rel=1e-4)
    assert 0.0 <= trainer._metrics["eval"]["mean_token_accuracy"][-1] <= 1.0


def test_batches_are_grouped_by_row_length(env, tmp_path):
    model, processor = load(env["align"])
    rows = dialogue_rows(records(env), env["data"] / "images", "single") * 2
    lengths = [row_length(r) for r in rows]
    assert lengths[0] == sum(len(m["content"]) for m in rows[0]["messages"])
    settings = dataclasses.replace(profile_settings(config.load(CONFIG), "smoke").sft, batch_size=4)

    def order(seed, grouped=True):
        args = training_args(settings, seed, tmp_path, max_steps=1)
        trainer = trainer_class()(model=model, args=args, train_dataset=to_dataset(rows),
                                         processing_class=processor, lengths=lengths if grouped else None)
        return list(iter(trainer._get_train_sampler()))

    def padded(idx):  # characters a batch of 4 pads to: the longest row times the rows
        return sum(4 * max(lengths[i] for i in idx[b:b + 4]) for b in range(0, len(idx), 4))

    grouped = order(0)
    assert sorted(grouped) == list(range(len(rows)))    # each row once per epoch
    assert order(0) == grouped and order(1) != grouped  # data_seed decides the order
    assert padded(grouped) < padded(order(0, grouped=False))


def test_single_turn_samples_carry_no_history(env):
    recs = records(env)[:3]
    rows = dialogue_rows(recs, env["data"] / "images", "single")
    pairs = [p for r in recs for p in snei.pairs(r)]
    assert len(rows) == len(pairs) == 5 * len(recs)
    for row, (q, a) in zip(rows, pairs):
        assert [m["role"] for m in row["messages"]] == ["user", "assistant"]
        assert row["messages"][0]["content"] == q.replace("<image>\n", "")
        assert row["messages"][1]["content"] == a
        assert len(row["images"]) == 1
    multi = dialogue_rows(recs, env["data"] / "images", "multi")
    assert len(multi) == 3 and len(multi[0]["messages"]) == 10
    assert "<image>" not in json.dumps([r["messages"] for r in rows + multi])


def test_generator_action_answers_parse_to_their_annotation(env):
    for split in ("train", "test"):
        for rec in records(env, split):
            a = rec["meta"]["action"]
            assert parse_action(snei.action_turn(rec)[1]) == (a["direction"], a["speed"])


def test_processor_normalises_like_the_tower_was_pretrained(env):
    from PIL import Image

    _, processor = load(env["align"])
    images = np.load(env["pretrain"] / "images.npy")[:3]
    got = processor.image_processor([Image.fromarray(x) for x in images], return_tensors="pt")
    assert torch.allclose(got["pixel_values"], normalize_images(images, "siglip"), atol=1e-6)


# ----------------------------------------------------------------------------- stages
def test_align_keeps_the_pretrained_tower_and_logs_the_loss(env):
    model, _ = load(env["align"])
    tower = {f"{k}": v for k, v in env["tower"].state_dict().items() if not k.startswith("head.")}
    assert same(part(state(model), "model.vision_tower."),
                {f"model.vision_tower.{k}": v for k, v in tower.items()})
    run = mlflow_runs("align").iloc[-1]
    assert len(loss_history(run["run_id"])) == 2
    assert float(run["params.samples"]) > 0


def test_frozen_tower_unchanged_projector_and_lm_trained(env, sft_frozen):
    before = state(load(env["align"])[0])
    after = state(sft_frozen[1])
    assert same(part(before, "model.vision_tower."), part(after, "model.vision_tower."))
    for prefix in ("model.multi_modal_projector.", "model.language_model.", "lm_head."):
        assert not same(part(before, prefix), part(after, prefix)), prefix
    run = mlflow_runs("sft").iloc[-1]
    assert len(loss_history(run["run_id"])) == 3 and run["tags.recipe"] == "test"


def test_trained_tower_changes(env):
    before = state(load(env["align"])[0])
    after = state(sft(env, env["root"] / "sft_trained", frozen="false"))
    assert not same(part(before, "model.vision_tower."), part(after, "model.vision_tower."))


def test_same_seed_same_weights(env, sft_frozen):
    again = sft(env, env["root"] / "sft_again")
    assert same(state(sft_frozen[1]), state(again))


def test_single_turn_sft_runs(env):
    sft(env, env["root"] / "sft_single", turns="single", steps=2)
    run = mlflow_runs("sft").sort_values("start_time").iloc[-1]
    assert run["params.turns"] == "single" and int(run["params.samples"]) == 5 * 24


def test_moeft_trains_only_experts_and_routers(env, sft_frozen):
    out = env["root"] / "moe"
    assert run_cli("moeft", "--config", CONFIG, "--profile", "smoke", "--init", sft_frozen[0],
                   "--data", env["data"], "--experts", 2, "--top-k", 1, "--seed", 0,
                   "--out", out, "--max-steps", 3) == 0
    after, _ = load(out)
    assert len(moe_blocks(after)) == 1 and after.config.socialnav_moe["layers"] == [0]
    start = load(sft_frozen[0])[0]
    upcycle(start, experts=2, top_k=1, seed=0, aux_loss_coef=0.01)
    b, a = state(start), state(after)
    moe = [k for k in a if ".mlp.experts." in k or ".mlp.router." in k]
    rest = [k for k in a if k not in moe]
    assert moe and all(torch.equal(a[k], b[k]) for k in rest)
    assert not all(torch.equal(a[k], b[k]) for k in moe if ".experts." in k)
    assert not all(torch.equal(a[k], b[k]) for k in moe if ".router." in k)
    run = mlflow_runs("moeft").iloc[-1]
    from mlflow.tracking import MlflowClient

    aux = MlflowClient().get_metric_history(run["run_id"], "aux_loss")
    assert len(aux) == 3 and all(m.value > 0 for m in aux)


def test_moe_model_reloads_with_identical_logits(env, sft_frozen, tmp_path):
    model, processor = load(sft_frozen[0])
    upcycle(model, experts=3, top_k=2, seed=1)
    import socialnav_moe.train.moeft as moeft
    from socialnav_moe.model.moe import moe_blocks as blocks

    moeft.set_trainable(model)
    rows = dialogue_rows(records(env)[:4], env["data"] / "images", "multi")
    settings = StageSettings(epochs=1, lr=1e-3, batch_size=2)
    common.train(model, processor, rows, settings, seed=0, max_steps=2)
    save(model, processor, tmp_path / "m")
    again, _ = load(tmp_path / "m")
    assert all(isinstance(b, MoEBlock) for b in blocks(again)) and len(blocks(again)) == 1
    batch = collate(processor, rows[:2])
    batch.pop("labels")
    with torch.no_grad():
        assert torch.equal(model.eval()(**batch).logits, again(**batch).logits)


def test_action_prompt_uses_ground_truth_history(env):
    rec = records(env, "test")[0]
    msgs = action_prompt(rec)
    k = snei.action_pair_index(rec)
    assert len(msgs) == 2 * k + 1 and msgs[-1]["role"] == "user"
    assert [m["content"] for m in msgs[1::2]] == [a for _, a in snei.pairs(rec)[:k]]
    assert action_prompt(rec, "single") == [msgs[-1]]


def test_bad_data_stops_with_one_line_and_no_output(env, sft_frozen, tmp_path, capsys):
    bad = tmp_path / "bad"
    (bad / "images").mkdir(parents=True)
    (bad / "train.jsonl").write_text('{"id": "x", "image": "missing.png", "conversations": []}\n')
    code = run_cli("sft", "--config", CONFIG, "--profile", "smoke", "--init", env["align"],
                   "--data", bad, "--seed", 0, "--out", tmp_path / "out")
    assert code == 2 and not (tmp_path / "out").exists()
    assert "train.jsonl" in capsys.readouterr().err


def test_clip_tower_loads_strictly_and_mismatch_is_an_input_error(env, tmp_path):

    from socialnav_moe.errors import InputError
    from socialnav_moe.train import align

    vcfg = env["settings"].model.vision
    clip = build_tower("clip", vcfg, seed=4)
    clip.save_pretrained(str(tmp_path / "clip" / "tower"))
    model, processor = align.build_tiny(env["settings"].model, "qwen", "clip", env["root"] / "tok",
                                        tmp_path / "clip", seed=0)
    got = {k: v for k, v in model.model.vision_tower.state_dict().items()}
    assert same(got, dict(clip.state_dict()))
    assert list(processor.image_processor.image_mean) == list(IMAGE_MEAN_STD["clip"][0])
    from PIL import Image

    images = np.load(env["pretrain"] / "images.npy")[:2]
    got = processor.image_processor([Image.fromarray(x) for x in images], return_tensors="pt")
    assert torch.allclose(got["pixel_values"], normalize_images(images, "clip"), atol=1e-5)
    with pytest.raises(InputError, match="tower is clip"):
        align.build_tiny(env["settings"].model, "phi", "siglip", env["root"] / "tok", tmp_path / "clip", 0)
    other = build_tower("siglip", dataclasses.replace(vcfg, hidden=vcfg.hidden * 2), seed=4)
    other.save_pretrained(str(tmp_path / "wide" / "tower"))
    with pytest.raises(InputError, match="hidden_size"):
        align.build_tiny(env["settings"].model, "phi", "siglip", env["root"] / "tok", tmp_path / "wide", 0)


def test_llava_format_alignment_corpus(env, tmp_path):
    from PIL import Image

    (tmp_path / "images").mkdir()
    recs = []
    for i in range(3):
        Image.fromarray(np.full((20, 20, 3), 40 * i, dtype=np.uint8)).save(tmp_path / "images" / f"{i}.png")
        recs.append({"id": str(i), "image": f"{i}.png", "conversations": [
            {"from": "human", "value": "<image>\nRender a clear and concise summary of the photo."},
            {"from": "gpt", "value": f"caption {i}"}]})
    (tmp_path / "chat.json").write_text(json.dumps(recs))
    rows = caption_rows(tmp_path, max_samples=2)
    assert len(rows) == 2 and rows[1]["messages"][1]["content"] == "caption 1"
    assert rows[0]["messages"][0]["content"] == "Render a clear and concise summary of the photo."
    npy_rows = caption_rows(env["pretrain"], max_samples=5)
    assert len(npy_rows) == 5 and npy_rows[0]["images"][0].size == (32, 32)


def test_step_one_reads_the_corpus_caption_or_its_dialogues_first_pair(env):
    """``caption_source``: the scene caption after an alignment instruction, or the first
    question (``<image>`` removed) and answer of the scene's dialogue, image for image."""
    recs = [json.loads(line) for line in (env["pretrain"] / "captions.jsonl").read_text().splitlines()[:4]]
    caps = caption_rows(env["pretrain"], max_samples=4)
    firsts = caption_rows(env["pretrain"], max_samples=4, source="first_turn")
    images = np.load(env["pretrain"] / "images.npy")[:4]
    for rec, cap, first, image in zip(recs, caps, firsts, images):
        q, a = rec["conversations"][0]["value"], rec["conversations"][1]["value"]
        assert cap["messages"][1]["content"] == rec["caption"]
        assert first["messages"] == [{"role": "user", "content": q.replace("<image>", "").strip()},
                                     {"role": "assistant", "content": a}]
        assert "<image>" in q and a != rec["caption"]
        assert (np.asarray(first["images"][0]) == image).all()
    with pytest.raises(ValueError, match="caption source"):
        caption_rows(env["pretrain"], source="dialogue")


def test_llava_558k_shaped_corpus_is_read_from_its_file_path_and_opened_lazily(tmp_path):
    """The paper profile's corpus: the path of ``blip_laion_cc_sbu_558k.json`` (a ``_meta.json``
    beside it), images under ``images/<shard>/``; rows hold paths, the dataset opens an image when
    its row is read; a missing image is one InputError naming its record."""
    from PIL import Image

    root = tmp_path / "LLaVA-Pretrain"
    recs = []
    for i in range(3):
        path = root / "images" / "00000" / f"00000{i}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.full((24, 24, 3), 60 * i, dtype=np.uint8)).save(path)
        recs.append({"id": f"00000{i}", "image": f"00000/00000{i}.jpg", "conversations": [
            {"from": "human", "value": "Give a brief description of the image.\n<image>"},
            {"from": "gpt", "value": f"a grey square {i}"}]})
    (root / "blip_laion_cc_sbu_558k.json").write_text(json.dumps(recs))
    (root / "blip_laion_cc_sbu_558k_meta.json").write_text(json.dumps([{"id": "x", "blip_caption": "y"}]))
    rows = caption_rows(root / "blip_laion_cc_sbu_558k.json")
    assert [r["images"][0] for r in rows] == [str(root / "images" / r["image"]) for r in recs]
    assert caption_rows(root) == rows                      # the folder: the meta file left out
    ds = to_dataset(rows)
    first = ds[1]["images"][0]
    assert first.mode == "RGB" and first.size == (24, 24) and first.getpixel((0, 0)) == (60, 60, 60)
    recs[2]["image"] = "00000/missing.jpg"
    (root / "blip_laion_cc_sbu_558k.json").write_text(json.dumps(recs))
    from socialnav_moe.errors import InputError

    with pytest.raises(InputError, match="000002.*image file not found"):
        caption_rows(root / "blip_laion_cc_sbu_558k.json")
