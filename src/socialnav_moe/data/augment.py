"""Photometric weather and lighting augmentation of the training set (paper, Sec. IV).

The paper doubles SNEI's 265 training images to 530 with "non-geometric transformation based
data augmentation ... to simulate variations in lighting and weather conditions". Here each
original image gets ``copies`` augmented copies, each with one of seven albumentations 2 effects:
rain, fog, snow, sun flare, shadow, brightness/contrast and gamma. Every effect is an
``ImageOnlyTransform``: pixels change, geometry never does, so the conversation (positions,
left/right, distances) stays true for the augmented image. The test set is never augmented.

Effects are tuned for small scenes (64 px, pedestrians a few pixels wide): clearly visible, but
they never wash out the content. Argument names are those of albumentations 2.0.8 (older names
are ignored there with only a warning; the tests build every effect with warnings as errors).
"""

from __future__ import annotations

import copy
import os
from collections import Counter
from pathlib import Path
from typing import Callable

os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")  # no PyPI version check at import

import albumentations as A
import numpy as np
from PIL import Image

from socialnav_moe import imaging, io
from socialnav_moe.data import snei

DEFAULT_SIZE = 64


def _rain(size: int = DEFAULT_SIZE) -> A.BasicTransform:
    # Thin light-grey streaks (1/8 of the image long, height/3 of them) and a darker sky; the
    # rain layer is blurred only on large images (a blur at 64 px smears it into a veil).
    return A.RandomRain(slant_range=(-3.0, 3.0), drop_length=max(2, size // 8), drop_width=1,
                        drop_color=(200, 200, 210), blur_value=max(1, size // 150),
                        brightness_coefficient=0.8, rain_type="default", p=1.0)


def _fog(size: int = DEFAULT_SIZE) -> A.BasicTransform:
    # Moderate haze: figures stay visible (the default fog_coef_range reaches 1, a white-out).
    return A.RandomFog(fog_coef_range=(0.35, 0.55), alpha_coef=0.1, p=1.0)


def _snow(size: int = DEFAULT_SIZE) -> A.BasicTransform:
    # A lighter, snow-covered ground ("bleach" raises the lightness of darker pixels, keeping
    # hue; the "texture" method shifts hues, turning red clothes orange) plus white flakes,
    # drawn as very short "drops" (albumentations has no flake-only transform).
    return A.Compose([
        A.RandomSnow(snow_point_range=(0.2, 0.35), brightness_coeff=1.5, method="bleach", p=1.0),
        A.RandomRain(slant_range=(-1.0, 1.0), drop_length=max(1, size // 64),
                     drop_width=max(1, size // 200), drop_color=(250, 250, 250), blur_value=1,
                     brightness_coefficient=1.0, rain_type="heavy", p=1.0),
    ], p=1.0)


def _sun_flare(size: int = DEFAULT_SIZE) -> A.BasicTransform:
    # "physics_based": a soft glow with diffraction spikes, visible at 64 px (the "overlay"
    # method's circles nearly vanish there). src_radius is in pixels (default 400): scaled.
    return A.RandomSunFlare(flare_roi=(0.0, 0.0, 1.0, 0.4), src_radius=max(8, int(size * 0.3)),
                            src_color=(255, 250, 225), angle_range=(0.0, 1.0),
                            num_flare_circles_range=(4, 8), method="physics_based", p=1.0)


def _shadow(size: int = DEFAULT_SIZE) -> A.BasicTransform:
    return A.RandomShadow(shadow_roi=(0.0, 0.3, 1.0, 1.0), num_shadows_limit=(1, 2),
                          shadow_dimension=5, shadow_intensity_range=(0.35, 0.6), p=1.0)


def _brightness_contrast(size: int = DEFAULT_SIZE) -> A.BasicTransform:
    # Dusk or glare: never a near-identity change (|brightness| >= 0.15).
    return A.OneOf([
        A.RandomBrightnessContrast(brightness_limit=(-0.35, -0.15), contrast_limit=(-0.25, 0.1),
                                   brightness_by_max=True, ensure_safe_range=False, p=1.0),
        A.RandomBrightnessContrast(brightness_limit=(0.15, 0.3), contrast_limit=(-0.25, 0.1),
                                   brightness_by_max=True, ensure_safe_range=False, p=1.0),
    ], p=1.0)


def _gamma(size: int = DEFAULT_SIZE) -> A.BasicTransform:
    # gamma_limit is in percent: < 100 brightens mid-tones, > 100 darkens them.
    return A.OneOf([
        A.RandomGamma(gamma_limit=(45, 70), p=1.0),
        A.RandomGamma(gamma_limit=(150, 200), p=1.0),
    ], p=1.0)


#: name -> factory(size) of a transform applied with p=1 (all photometric, ImageOnlyTransform).
EFFECTS: dict[str, Callable[..., A.BasicTransform]] = {
    "rain": _rain,
    "fog": _fog,
    "snow": _snow,
    "sun_flare": _sun_flare,
    "shadow": _shadow,
    "brightness_contrast": _brightness_contrast,
    "gamma": _gamma,
}


def build(effect: str, size: int = DEFAULT_SIZE, seed: int | None = None) -> A.Compose:
    """The effect as an ``A.Compose`` (p=1) seeded with ``seed``."""
    if effect not in EFFECTS:
        raise ValueError(f"unknown effect {effect!r}; known: {', '.join(EFFECTS)}")
    return A.Compose([EFFECTS[effect](size)], p=1.0, seed=seed)


def augment_image(img: np.ndarray, effect: str, seed: int) -> np.ndarray:
    """Apply one effect to an RGB uint8 image (H, W, 3); the same seed gives the same pixels."""
    img = np.ascontiguousarray(img, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an RGB image (H, W, 3), got shape {img.shape}")
    out = build(effect, size=min(img.shape[:2]), seed=int(seed))(image=img)["image"]
    return np.ascontiguousarray(out, dtype=np.uint8)


def _aug_path(image: str, k: int) -> str:
    """``dir/x.jpg`` -> ``aug/dir/x-aug<k>.png`` (flat images: ``aug/<stem>-aug<k>.png``)."""
    p = Path(image)
    return (Path("aug") / p.parent / f"{p.stem}-aug{k}.png").as_posix()


def augment_dataset(src: Path, out: Path, seed: int, copies: int) -> dict:
    """Build ``out`` = ``src`` with ``copies`` augmented copies of every training image.

    out/train.jsonl: each original record followed by its copies (id ``<id>-aug<k>``, image
    ``aug/<stem>-aug<k>.png``, ``meta.augmentation`` = effect, conversations unchanged);
    out/test.jsonl (and out/val.jsonl where ``src`` has one): unchanged; out/images/: all
    original images plus the augmented ones. Effects are dealt in seeded, shuffled rounds of all
    seven, so each is used about equally (the copies of one image get different effects). The
    folder appears whole or not at all. Returns a summary dict.
    """
    src, out = Path(src), Path(out)
    if copies < 1:
        raise ValueError(f"copies must be >= 1, got {copies}")
    src_images = src / "images"
    train = snei.load_dataset(src / "train.jsonl", src_images)
    held_out = {split: snei.load_dataset(src / f"{split}.jsonl", src_images)
                for split in ["test"] + (["val"] if (src / "val.jsonl").exists() else [])}
    test = held_out["test"]

    rng = np.random.default_rng(seed)
    names = list(EFFECTS)
    deck: list[str] = []

    def deal(exclude: set[str]) -> str:
        """Next effect of the shuffled deck, avoiding ones this image already got."""
        for _ in range(2):
            for j in range(len(deck) - 1, -1, -1):
                if deck[j] not in exclude:
                    return deck.pop(j)
            deck.extend(names[i] for i in rng.permutation(len(names)))
        return deck.pop()  # more copies than effects

    # One augmented image per (original image, k), shared by records that show the same image.
    plan: dict[tuple[str, int], tuple[str, str, int]] = {}  # -> (aug path, effect, seed)
    for n, image in enumerate(dict.fromkeys(r["image"] for r in train)):
        got: set[str] = set()
        for k in range(1, copies + 1):
            child = np.random.SeedSequence([seed, n, k]).generate_state(1)[0]
            effect = deal(got)
            got.add(effect)
            plan[image, k] = (_aug_path(image, k), effect, int(child))

    out_train: list[dict] = []
    for rec in train:
        out_train.append(rec)
        for k in range(1, copies + 1):
            path, effect, _ = plan[rec["image"], k]
            aug = copy.deepcopy(rec)
            aug["id"] = f"{rec['id']}-aug{k}"
            aug["image"] = path
            aug["meta"]["augmentation"] = effect
            aug["meta"]["augmented_from"] = rec["id"]
            out_train.append(aug)

    with io.atomic_path(out, is_dir=True) as tmp:
        images = tmp / "images"
        snei.copy_images(train + [r for recs in held_out.values() for r in recs], src_images, images)
        for (image, _k), (path, effect, child) in plan.items():
            arr = np.asarray(imaging.open_rgb(src_images / image))
            dst = images / path
            dst.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(augment_image(arr, effect, child)).save(dst)
        io.write_jsonl(tmp / "train.jsonl", out_train)
        for split, recs in held_out.items():
            io.write_jsonl(tmp / f"{split}.jsonl", recs)

    used = Counter(effect for _, effect, _ in plan.values())
    summary = {"train": len(out_train), "original": len(train),
               "augmented": len(out_train) - len(train),
               "test": len(test), "effects": {name: used.get(name, 0) for name in names}}
    effects = " ".join(f"{k}={v}" for k, v in summary["effects"].items())
    print(f"augment: {summary['train']} train records ({summary['original']} original + "
          f"{summary['augmented']} augmented), {summary['test']} test -> {out}; effects: {effects}")
    return summary


def main(args, ctx) -> int:
    """``augment --config --profile --src --out``: settings ``profiles.<p>.augment``."""
    settings = ctx.settings.augment
    augment_dataset(Path(args.src), Path(args.out), settings.seed, settings.copies)
    return 0
