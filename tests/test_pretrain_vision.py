import argparse
import csv
import dataclasses
import json
import math

import numpy as np
import pytest
import torch
import yaml
from PIL import Image

from socialnav_moe.context import load_context  # noqa: E402
from socialnav_moe.errors import InputError
from socialnav_moe.settings import PretrainVisionSettings, VisionSizes  # noqa: E402
from socialnav_moe.train.vision import losses as L
from socialnav_moe.train.vision import pretrain as pv
from socialnav_moe.train.vision.probe import PROBE_L2_GRID, fit_logistic, linear_probe  # noqa: E402
from socialnav_moe.train.vision.tower import IMAGE_MEAN_STD, build_tower, load_tower, normalize_images  # noqa: E402

TINY_V = VisionSizes(image_size=16, patch=8, hidden=16, layers=1, heads=2, intermediate=32)
TINY_PV = PretrainVisionSettings(steps=40, batch_size=16, lr=3e-3, weight_decay=0.01, caption_hidden=16, seed=3)
SIDES = ("left", "centre", "right")
COLOURS = {"red": (230, 30, 30), "green": (30, 200, 40), "blue": (40, 60, 230)}


def fake_corpus(n: int, size: int, seed: int = 0):
    """A coloured square on the left, centre or right of a grey image; the caption says so."""
    rng = np.random.default_rng(seed)
    images = np.full((n, size, size, 3), 110, dtype=np.uint8)
    images += rng.integers(0, 20, images.shape, dtype=np.uint8)
    captions, sides = [], []
    w = size // 3
    for i in range(n):
        side, colour = int(rng.integers(3)), list(COLOURS)[int(rng.integers(3))]
        images[i, size // 4: size // 4 + w, side * w: side * w + w] = COLOURS[colour]
        captions.append(f"a {colour} person stands on the {SIDES[side]} of the path .")
        sides.append(side)
    return images, captions, np.array(sides)


# ----------------------------------------------------------------------------- losses
def test_sigmoid_loss_matches_double_loop():
    g = torch.Generator().manual_seed(0)
    img, txt = torch.randn(5, 7, generator=g), torch.randn(5, 7, generator=g)
    t_prime, b = torch.tensor(math.log(10.0)), torch.tensor(-3.0)
    x = img / img.norm(dim=1, keepdim=True)
    y = txt / txt.norm(dim=1, keepdim=True)
    total = 0.0
    for i in range(5):
        for j in range(5):
            z = 1.0 if i == j else -1.0
            logit = math.exp(t_prime.item()) * float(x[i] @ y[j]) + b.item()
            total += -math.log(1.0 / (1.0 + math.exp(-z * logit)))
    expected = total / 5  # SigLIP Algorithm 1: sum over pairs / batch size
    got = L.siglip_sigmoid_loss(img, txt, t_prime, b)
    assert got.item() == pytest.approx(expected, rel=1e-5)


def test_infonce_matches_hand_computation():
    g = torch.Generator().manual_seed(1)
    img, txt = torch.randn(4, 6, generator=g), torch.randn(4, 6, generator=g)
    scale = torch.tensor(math.log(1 / 0.07))
    x = img / img.norm(dim=1, keepdim=True)
    y = txt / txt.norm(dim=1, keepdim=True)
    s = [[math.exp(scale.item()) * float(x[i] @ y[j]) for j in range(4)] for i in range(4)]
    img_to_txt = [-(s[i][i] - math.log(sum(math.exp(v) for v in s[i]))) for i in range(4)]
    txt_to_img = [-(s[j][j] - math.log(sum(math.exp(s[i][j]) for i in range(4))))
                  for j in range(4)]
    expected = (sum(img_to_txt) / 4 + sum(txt_to_img) / 4) / 2
    assert L.clip_infonce_loss(img, txt, scale).item() == pytest.approx(expected, rel=1e-5)


def test_losses_prefer_matching_pairs():
    e = torch.eye(4) * 3
    shuffled = e[[1, 2, 3, 0]]
    t, b = torch.tensor(L.SIGLIP_INIT_T_PRIME), torch.tensor(L.SIGLIP_INIT_BIAS)
    assert L.siglip_sigmoid_loss(e, e, t, b) < L.siglip_sigmoid_loss(e, shuffled, t, b)
    s = torch.tensor(L.CLIP_INIT_LOGIT_SCALE)
    assert L.clip_infonce_loss(e, e, s) < L.clip_infonce_loss(e, shuffled, s)


# ----------------------------------------------------------------------------- images
def test_sincos_positions_by_hand():
    from socialnav_moe.train.vision.tower import sincos_2d

    grid, dim = 3, 8
    emb = sincos_2d(grid, dim)
    q = dim // 4
    for r in range(grid):
        for c in range(grid):
            want = []
            for pos in (r, c):
                freqs = [1.0 / 10000 ** (k / q) for k in range(q)]
                want += [math.sin(pos * f) for f in freqs] + [math.cos(pos * f) for f in freqs]
            assert emb[r * grid + c].tolist() == pytest.approx(want, abs=1e-6)


@pytest.mark.parametrize("vision", ["siglip", "clip"])
def test_tower_positions_start_from_sincos(vision):
    from socialnav_moe.train.vision.tower import sincos_2d

    vcfg = VisionSizes(hidden=32, intermediate=64, layers=1, heads=2, image_size=32, patch=8)
    w = build_tower(vision, vcfg, seed=0).get_submodule("embeddings").position_embedding.weight
    assert torch.equal(w[-16:], sincos_2d(4, 32))
    assert w.requires_grad and (w.shape[0] == 16 or not w[0].any())  # CLIP's CLS position: 0


def test_normalisation_table():
    img = np.zeros((1, 2, 2, 3), dtype=np.uint8)
    img[0, 0, 0] = 255
    x = normalize_images(img, "siglip")
    assert x.shape == (1, 3, 2, 2)
    assert x[0, :, 0, 0].tolist() == [1.0, 1.0, 1.0] and x[0, :, 1, 1].tolist() == [-1.0] * 3
    mean, std = IMAGE_MEAN_STD["clip"]
    c = normalize_images(img, "clip")
    assert c[0, 0, 1, 1].item() == pytest.approx(-mean[0] / std[0])
    with pytest.raises(ValueError):
        normalize_images(img.astype(np.float32), "clip")


# ----------------------------------------------------------------------------- training
@pytest.mark.parametrize("vision", ["siglip", "clip"])
def test_short_run_lowers_loss_deterministically(vision):
    images, captions, _ = fake_corpus(128, 16)
    a = pv.pretrain(vision, TINY_V, TINY_PV, images, captions, log=None)
    b = pv.pretrain(vision, TINY_V, TINY_PV, images, captions, log=None)
    losses = [l for _, l in a.losses]
    assert len(losses) == TINY_PV.steps and a.losses[0][0] == 1
    assert np.mean(losses[-5:]) < np.mean(losses[:5]) - 0.05
    assert a.metrics["final_loss"] == b.metrics["final_loss"]
    assert a.losses == b.losses
    for p, q in zip(a.tower.parameters(), b.tower.parameters()):
        assert torch.equal(p, q)
    # the random tower of the same seed is the pretrained tower's starting point
    r = build_tower(vision, TINY_V, TINY_PV.seed)
    assert any(not torch.equal(p, q) for p, q in zip(a.tower.parameters(), r.parameters()))
    assert torch.equal(next(r.parameters()),
                       next(build_tower(vision, TINY_V, TINY_PV.seed).parameters()))


@pytest.mark.parametrize("vision", ["siglip", "clip"])
def test_saved_tower_round_trip(vision, tmp_path):
    images, _, _ = fake_corpus(6, 16)
    tower = build_tower(vision, TINY_V, 0).eval()
    tower.save_pretrained(str(tmp_path / "tower"))
    assert (tmp_path / "tower" / "model.safetensors").is_file()
    loaded = load_tower(tmp_path / "tower", vision)
    assert type(loaded) is type(tower)
    x = normalize_images(images, vision)
    with torch.no_grad():
        a, b = tower(pixel_values=x), loaded(pixel_values=x)
    assert torch.equal(a.last_hidden_state, b.last_hidden_state)
    assert torch.equal(a.pooler_output, b.pooler_output)


# ----------------------------------------------------------------------------- probe
def test_logistic_fit_is_the_minimum():
    """At the fitted weights the autograd gradient of each model's objective vanishes (so the
    hand-written gradient in fit_logistic is right), for several models fitted at once."""
    g = torch.Generator().manual_seed(2)
    x = torch.randn(40, 5, generator=g)
    y = torch.randint(0, 3, (40,), generator=g)
    mask = torch.ones(2, 40)
    mask[1, :10] = 0
    w, b = fit_logistic(x, y, 3, [0.01, 0.1], weights=mask, max_iter=300)
    for k, (l2, rows) in enumerate([(0.01, slice(0, 40)), (0.1, slice(10, 40))]):
        wk, bk = w[k].clone().requires_grad_(), b[k].clone().requires_grad_()
        loss = torch.nn.functional.cross_entropy(x[rows] @ wk + bk, y[rows]) + l2 * (wk ** 2).sum()
        loss.backward()
        assert wk.grad.abs().max() < 1e-3 and bk.grad.abs().max() < 1e-3


def test_probe_separates_separable_features():
    g = torch.Generator().manual_seed(0)
    centres = torch.randn(4, 8, generator=g) * 4
    ytr, yte = torch.arange(80) % 4, torch.arange(40) % 4
    xtr = centres[ytr] + torch.randn(80, 8, generator=g)
    xte = centres[yte] + torch.randn(40, 8, generator=g)
    r = linear_probe(xtr, ytr, xte, yte, n_classes=6)
    assert r["accuracy"] >= 0.95 and r["l2"] in PROBE_L2_GRID
    noise = linear_probe(torch.randn(80, 8, generator=g), ytr,
                            torch.randn(40, 8, generator=g), yte, n_classes=4)
    assert noise["accuracy"] < 0.6


# ----------------------------------------------------------------------------- CLI
DIRS = {0: "turn right", 1: "stop", 2: "turn left"}


def _write_dataset(folder, n, size, seed):
    images, _, sides = fake_corpus(n, size, seed)
    (folder / "images").mkdir(parents=True)
    for split, rng in (("train", range(0, n - n // 3)), ("test", range(n - n // 3, n))):
        with open(folder / f"{split}.jsonl", "w") as fh:
            for i in rng:
                Image.fromarray(images[i]).save(folder / "images" / f"{i}.png")
                d = DIRS[int(sides[i])]
                question = "<image>\nWhat should the robot do?"
                rec = {"id": str(i), "image": f"{i}.png",
                       "conversations": [{"from": "human", "value": question},
                                         {"from": "gpt", "value": f"{d}, slowly."}],
                       "meta": {"turn_kinds": ["action"],
                                "action": {"direction": d, "speed": "slow"},
                                "acceptable": [[d, "slow"], ["stop", "slow"]]}}
                fh.write(json.dumps(rec) + "\n")


def _config(tmp_path):
    cfg = yaml.safe_load(open("config.yaml"))
    cfg["profiles"]["smoke"]["model"]["vision"] = dataclasses.asdict(TINY_V)
    cfg["profiles"]["smoke"]["pretrain_vision"] = dataclasses.asdict(dataclasses.replace(TINY_PV, steps=20))
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_main_writes_tower_probe_and_loss(tmp_path):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    images, captions, sides = fake_corpus(96, 16, seed=5)
    np.save(corpus / "images.npy", images)
    with open(corpus / "captions.jsonl", "w") as fh:
        for i, c in enumerate(captions):
            action = {"direction": DIRS[int(sides[i])], "speed": "slow"}
            fh.write(json.dumps({"id": str(i), "caption": c, "action": action}) + "\n")
    _write_dataset(tmp_path / "data", 30, 16, seed=7)
    out = tmp_path / "out"
    args = argparse.Namespace(config=str(_config(tmp_path)), profile="smoke", vision="siglip",
                              corpus=str(corpus), data=str(tmp_path / "data"), out=str(out))
    ctx = load_context(args.config, args.profile)
    assert pv.main(args, ctx) == 0
    probe = json.loads((out / "probe.json").read_text())
    assert not set(pv.TIMINGS) & set(probe)          # timings are logged, not saved: rebuilds are byte-identical
    for key in ("vision", "steps", "final_loss", "probe_action_accuracy",
                "probe_direction_accuracy", "random_tower_probe_action_accuracy",
                "random_tower_probe_direction_accuracy", "constant_answer_accuracy"):
        assert key in probe
    assert probe["vision"] == "siglip" and probe["steps"] == 20
    assert 0.0 <= probe["probe_action_accuracy"] <= 1.0
    assert 0.0 <= probe["corpus_probe_action_accuracy"] <= 1.0
    assert probe["n_corpus_probe_train"] + probe["n_corpus_probe_heldout"] == 96
    assert 0.0 <= probe["corpus_probe_heldout_action_accuracy"] <= 1.0
    assert probe["constant_acceptable_rate"] >= probe["constant_answer_accuracy"]
    assert set(probe["by_features"]) == {"pooled", "mean"}
    rows = list(csv.DictReader(open(out / "loss.csv")))
    assert len(rows) == 20 and rows[0]["step"] == "1"
    load_tower(out / "tower", "siglip")
    assert not list(tmp_path.glob(".out.*"))

    # bad corpus: one caption short -> one clear error, the previous output untouched
    with open(corpus / "captions.jsonl") as fh:
        lines = fh.readlines()
    (corpus / "captions.jsonl").write_text("".join(lines[:-1]))
    with pytest.raises(InputError, match="95 captions for 96 images"):
        pv.main(args, ctx)
    assert json.loads((out / "probe.json").read_text()) == probe
