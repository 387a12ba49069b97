"""Photometric augmentation: visible, geometry-preserving, deterministic; dataset doubling."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import albumentations as A
import numpy as np
import pytest
from PIL import Image, ImageDraw

from socialnav_moe import cli
from socialnav_moe.data import augment, snei

ROOT = Path(__file__).resolve().parents[1]
SEEDS = range(6)


def scene(size: int = 64) -> np.ndarray:
    """Sky, floor, two small 'pedestrians' and an obstacle, like a rendered 64 px scene."""
    im = Image.new("RGB", (size, size), (150, 180, 220))
    d = ImageDraw.Draw(im)
    d.rectangle([0, 24, 63, 63], fill=(110, 110, 100))
    d.rectangle([10, 30, 14, 44], fill=(200, 40, 40))
    d.rectangle([40, 34, 43, 46], fill=(40, 60, 200))
    d.rectangle([25, 50, 38, 58], fill=(60, 160, 60))
    return np.asarray(im)


def square(size: int = 64, box=(36, 40, 52, 56)) -> np.ndarray:
    """Black background, one white square (x0, y0, x1, y1 exclusive)."""
    img = np.zeros((size, size, 3), np.uint8)
    x0, y0, x1, y1 = box
    img[y0:y1, x0:x1] = 255
    return img


def leaves(t):
    if isinstance(t, A.BaseCompose):
        for c in t.transforms:
            yield from leaves(c)
    else:
        yield t


def test_seven_effects():
    assert set(augment.EFFECTS) == {"rain", "fog", "snow", "sun_flare", "shadow",
                                    "brightness_contrast", "gamma"}


@pytest.mark.parametrize("effect", sorted(augment.EFFECTS))
def test_builds_without_warnings_and_is_photometric(effect):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # albumentations 2 warns on ignored (old) arguments
        for size in (32, 64, 512):
            t = augment.EFFECTS[effect](size)
            ts = list(leaves(t))
            assert ts and all(isinstance(x, A.ImageOnlyTransform) for x in ts), ts
            assert t.p == 1.0
            augment.augment_image(scene(64), effect, 0)


@pytest.mark.parametrize("effect", sorted(augment.EFFECTS))
def test_changes_pixels_keeps_shape(effect):
    img = scene()
    for seed in SEEDS:
        out = augment.augment_image(img, effect, seed)
        assert out.shape == img.shape and out.dtype == np.uint8
        diff = np.abs(out.astype(int) - img).mean()
        assert diff > 1.0, (effect, seed, diff)  # clearly visible on average
        # ... but the content survives: the figures still stand out from the floor
        corr = np.corrcoef(out.reshape(-1).astype(float), img.reshape(-1).astype(float))[0, 1]
        assert corr > 0.5, (effect, seed, corr)


@pytest.mark.parametrize("effect", sorted(augment.EFFECTS))
def test_geometry_kept(effect):
    box = (36, 40, 52, 56)
    img = square(box=box)
    x0, y0, x1, y1 = box
    inside = np.zeros(img.shape[:2], bool)
    inside[y0:y1, x0:x1] = True
    ring = np.zeros_like(inside)
    ring[y0 - 3:y1 + 3, x0 - 3:x1 + 3] = True
    ring &= ~inside
    for seed in SEEDS:
        gray = augment.augment_image(img, effect, seed).astype(float).mean(axis=2)
        # the square is still where it was and still has edges: brighter than its surround
        assert gray[inside].mean() > gray[ring].mean() + 40, (effect, seed)
        # and the brightest 16x16 window of the image is (about) the square
        win = np.lib.stride_tricks.sliding_window_view(gray, (16, 16)).mean(axis=(2, 3))
        wy, wx = np.unravel_index(np.argmax(win), win.shape)
        assert abs(wx - x0) <= 2 and abs(wy - y0) <= 2, (effect, seed, wx, wy)


@pytest.mark.parametrize("effect", sorted(augment.EFFECTS))
def test_deterministic(effect):
    img = scene()
    a = augment.augment_image(img, effect, 123)
    b = augment.augment_image(img, effect, 123)
    assert np.array_equal(a, b)
    others = [augment.augment_image(img, effect, s) for s in SEEDS]
    assert any(not np.array_equal(a, o) for o in others)


def test_input_untouched_and_rgb_required():
    img = scene()
    before = img.copy()
    augment.augment_image(img, "rain", 0)
    assert np.array_equal(img, before)
    with pytest.raises(ValueError):
        augment.augment_image(img[..., 0], "rain", 0)
    with pytest.raises(ValueError):
        augment.augment_image(img, "hail", 0)


# ----------------------------------------------------------------------------- datasets
def make_dataset(root: Path, n_train: int, n_test: int) -> Path:
    rng = np.random.default_rng(0)
    (root / "images").mkdir(parents=True)

    def rec(rid, image):
        arr = scene().copy()
        arr[rng.integers(30, 60), rng.integers(0, 60)] = (255, 255, 0)
        Image.fromarray(arr).save(root / "images" / image)
        return {"id": rid, "image": image, "conversations": [
            {"from": "human", "value": "<image>\nWhere are the people?"},
            {"from": "gpt", "value": f"One is on the left ({rid})."},
            {"from": "human", "value": "What should the robot do next?"},
            {"from": "gpt", "value": "Keep right and slow down."}],
            "meta": {"turn_kinds": ["other", "action"], "action": "slow_right"}}

    train = [rec(f"train-{i:03d}", f"train-{i:03d}.png") for i in range(n_train)]
    test = [rec(f"test-{i:03d}", f"test-{i:03d}.png") for i in range(n_test)]
    snei.write_records(root / "train.jsonl", train)
    snei.write_records(root / "test.jsonl", test)
    return root


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def test_augment_dataset(tmp_path, capsys):
    src = make_dataset(tmp_path / "original", n_train=14, n_test=3)
    out = tmp_path / "augmented"
    summary = augment.augment_dataset(src, out, seed=17, copies=1)
    assert "28 train records" in capsys.readouterr().out
    train = snei.load_dataset(out / "train.jsonl", out / "images")  # valid dataset
    orig = read_jsonl(src / "train.jsonl")
    assert len(train) == 28 and summary["train"] == 28
    assert read_jsonl(out / "test.jsonl") == read_jsonl(src / "test.jsonl")  # never augmented
    assert not (out / "val.jsonl").exists()                               # none in src
    for i, o in enumerate(orig):
        r, a = train[2 * i], train[2 * i + 1]
        assert r == o
        assert a["id"] == f"{o['id']}-aug1"
        assert a["image"] == f"aug/{Path(o['image']).stem}-aug1.png"
        assert a["conversations"] == o["conversations"]
        assert a["meta"]["augmentation"] in augment.EFFECTS
        assert a["meta"]["turn_kinds"] == o["meta"]["turn_kinds"]
        x = np.asarray(Image.open(out / "images" / a["image"]))
        y = np.asarray(Image.open(src / "images" / o["image"]))
        assert x.shape == y.shape and not np.array_equal(x, y)
        copied = (out / "images" / o["image"]).read_bytes()
        assert copied == (src / "images" / o["image"]).read_bytes()
    for t in read_jsonl(src / "test.jsonl"):
        assert (out / "images" / t["image"]).is_file()
    # 14 images, 7 effects: dealt in shuffled rounds, each used exactly twice
    used = [a["meta"]["augmentation"] for a in train[1::2]]
    assert {e: used.count(e) for e in augment.EFFECTS} == dict.fromkeys(augment.EFFECTS, 2)
    assert summary["effects"] == dict.fromkeys(augment.EFFECTS, 2)


def test_a_validation_split_is_copied_unchanged(tmp_path, capsys):
    src = make_dataset(tmp_path / "original", n_train=2, n_test=1)
    val = read_jsonl(src / "test.jsonl")
    val[0]["id"], val[0]["image"] = "val-000", "val-000.png"
    (src / "images" / "val-000.png").write_bytes((src / "images" / "test-000.png").read_bytes())
    snei.write_records(src / "val.jsonl", val)
    out = tmp_path / "augmented"
    augment.augment_dataset(src, out, seed=17, copies=1)
    assert read_jsonl(out / "val.jsonl") == val and (out / "images" / "val-000.png").is_file()


def test_augment_dataset_deterministic_and_copies(tmp_path, capsys):
    src = make_dataset(tmp_path / "original", n_train=4, n_test=2)
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    augment.augment_dataset(src, a, seed=5, copies=2)
    augment.augment_dataset(src, b, seed=5, copies=2)
    augment.augment_dataset(src, c, seed=6, copies=2)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files)
    train = read_jsonl(a / "train.jsonl")
    assert len(train) == 12
    assert [r["id"] for r in train[:3]] == ["train-000", "train-000-aug1", "train-000-aug2"]
    for i in range(0, 12, 3):  # the two copies of an image get different effects
        assert train[i + 1]["meta"]["augmentation"] != train[i + 2]["meta"]["augmentation"]
    diff = [f for f in files if f.parts[:2] == ("images", "aug")
            and (a / f).read_bytes() != (c / f).read_bytes()]
    assert diff  # another seed, other pixels


def test_augment_cli_and_atomic(tmp_path, capsys):
    src = make_dataset(tmp_path / "original", n_train=3, n_test=1)
    out = tmp_path / "augmented"
    argv = ["augment", "--config", str(ROOT / "config.yaml"), "--profile", "smoke",
            "--src", str(src), "--out", str(out)]
    assert cli.main(argv) == 0
    assert len(read_jsonl(out / "train.jsonl")) == 6
    capsys.readouterr()
    # a broken source: one error line, and the existing output is left as it was
    before = (out / "train.jsonl").read_bytes()
    (src / "images" / "test-000.png").write_bytes(b"broken")
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert "test-000: unreadable image" in err
    assert (out / "train.jsonl").read_bytes() == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    (src / "test.jsonl").unlink()
    fresh = tmp_path / "fresh"
    assert cli.main(argv[:-1] + [str(fresh)]) == 2
    assert not fresh.exists()
