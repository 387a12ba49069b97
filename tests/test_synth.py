"""The `synth` stage: record format, split sizes, determinism, atomicity, pretraining corpus."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from socialnav_moe import cli
from socialnav_moe.data import draw, synth
from socialnav_moe.data.scene_model import NORMS, Scene
from socialnav_moe.settings import SyntheticData

SETTINGS = SyntheticData(source="synthetic", n_train=6, n_test=3, image_size=32, pretrain_scenes=40, seed=5)


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text(encoding="utf-8").splitlines()]


def tree_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    synth.generate(SETTINGS, root / "data", root / "pre")
    return root / "data", root / "pre"


def test_split_sizes_and_images(generated):
    data, _ = generated
    train, test = read_jsonl(data / "train.jsonl"), read_jsonl(data / "test.jsonl")
    assert [r["id"] for r in train] == [f"train-{i:04d}" for i in range(6)]
    assert [r["id"] for r in test] == [f"test-{i:04d}" for i in range(3)]
    assert sorted(p.name for p in (data / "images").iterdir()) == sorted(
        r["image"] for r in train + test)
    with Image.open(data / "images" / train[0]["image"]) as img:
        assert img.format == "PNG" and img.mode == "RGB" and img.size == (32, 32)


def test_record_layout_and_meta(generated):
    data, _ = generated
    for rec in read_jsonl(data / "train.jsonl") + read_jsonl(data / "test.jsonl"):
        assert set(rec) == {"id", "image", "conversations", "meta"}
        turns, meta = rec["conversations"], rec["meta"]
        assert [t["from"] for t in turns] == ["human", "gpt"] * 5
        assert turns[0]["value"].startswith("<image>\n")
        assert meta["turn_kinds"] == ["perception", "prediction", "reasoning", "action",
                                      "explanation"]
        action = [meta["action"]["direction"], meta["action"]["speed"]]
        assert action in meta["acceptable"] and set(meta["norms"]) <= set(NORMS)
        sc = Scene.from_dict(meta["scene"])
        with Image.open(data / "images" / rec["image"]) as img:     # the image shows the scene
            assert np.array_equal(np.asarray(img), draw.render(sc, 32))


def test_same_seed_gives_identical_bytes(generated, tmp_path, monkeypatch):
    monkeypatch.setattr(synth, "CHUNK", 15)              # several chunks, over two processes
    synth.generate(SETTINGS, tmp_path / "data", tmp_path / "pre", workers=2)
    for ours, theirs in zip(generated, (tmp_path / "data", tmp_path / "pre")):
        assert tree_bytes(ours) == tree_bytes(theirs)


def test_other_seed_gives_other_data(generated, tmp_path):
    other = dataclasses.replace(SETTINGS, seed=6, pretrain_scenes=0)
    synth.generate(other, tmp_path / "data")
    assert (tmp_path / "data" / "train.jsonl").read_bytes() != (
        generated[0] / "train.jsonl").read_bytes()


def test_pretraining_corpus(generated):
    data, pre = generated
    captions = read_jsonl(pre / "captions.jsonl")
    images = np.load(pre / "images.npy")
    assert images.shape == (40, 32, 32, 3) and images.dtype == np.uint8
    assert [c["id"] for c in captions] == [f"pre-{i:05d}" for i in range(40)]
    for c in captions:
        assert c["caption"] and [c["action"]["direction"], c["action"]["speed"]] in c["acceptable"]
    finetune = {np.asarray(Image.open(p)).tobytes() for p in (data / "images").iterdir()}
    assert not finetune & {img.tobytes() for img in images}


def test_pretraining_scenes_never_repeat_a_finetuning_scene():
    first, _ = synth.draw_scene(5, synth.PRETRAIN, 0, frozenset())
    redrawn, _ = synth.draw_scene(5, synth.PRETRAIN, 0, frozenset({synth.scene_key(first)}))
    assert redrawn != first
    finetune, _ = synth.draw_scene(5, synth.FINETUNE, 0, frozenset())
    assert finetune != first                                   # separate seed streams


def test_validation_scenes_are_their_own_stream(generated, tmp_path):
    with_val = dataclasses.replace(SETTINGS, n_val=4, pretrain_scenes=0)
    synth.generate(with_val, tmp_path / "data")
    data = tmp_path / "data"
    for split in ("train", "test"):             # train and test do not change with n_val
        assert (data / f"{split}.jsonl").read_bytes() == (generated[0] / f"{split}.jsonl").read_bytes()
    val = read_jsonl(data / "val.jsonl")
    assert [r["id"] for r in val] == [f"val-{i:04d}" for i in range(4)]
    assert all((data / "images" / r["image"]).exists() for r in val)
    # stream 2, index i: the same scenes whatever the size of train and test
    first, _ = synth.draw_scene(SETTINGS.seed, synth.VAL, 0, frozenset())
    assert Scene.from_dict(val[0]["meta"]["scene"]) == first
    scenes = [json.dumps(r["meta"]["scene"], sort_keys=True)
              for split in ("train", "test", "val") for r in read_jsonl(data / f"{split}.jsonl")]
    assert len(set(scenes)) == len(scenes)
    assert not (generated[0] / "val.jsonl").exists()          # n_val 0: no file


def test_failure_leaves_nothing(tmp_path, monkeypatch):
    def broken(*args):
        raise RuntimeError("boom")
    monkeypatch.setattr(synth.draw, "render", broken)
    with pytest.raises(RuntimeError):
        synth.generate(SETTINGS, tmp_path / "data", tmp_path / "pre")
    assert list(tmp_path.iterdir()) == []


def test_cli_smoke_profile(tmp_path, capsys):
    assert cli.main(["synth", "--profile", "smoke", "--out", str(tmp_path / "d"),
                     "--pretrain-out", str(tmp_path / "p")]) == 0
    assert len(read_jsonl(tmp_path / "d" / "train.jsonl")) == 24
    assert len(read_jsonl(tmp_path / "d" / "test.jsonl")) == 8
    assert len(read_jsonl(tmp_path / "d" / "val.jsonl")) == 4
    assert np.load(tmp_path / "p" / "images.npy", mmap_mode="r").shape == (400, 32, 32, 3)
    assert "pretraining corpus 400/400" in capsys.readouterr().err
