"""The dataset report: example scenes with their dialogues (the paper's "SNEI dataset example"
figure), one image under each augmentation, and a table of dataset statistics, followed by the
data checks of :mod:`socialnav_moe.report.data_checks` where ``--checks`` names their files."""

from __future__ import annotations

import collections
import csv
import io
import textwrap
from pathlib import Path

import numpy as np

from socialnav_moe import imaging
from socialnav_moe.io import atomic_path

SPLITS = (("train", "original", "train.jsonl"), ("train_augmented", "augmented", "train.jsonl"),
          ("test", "original", "test.jsonl"))


def _load(folder: Path, name: str) -> list[dict]:
    from socialnav_moe.data.snei import load_dataset
    return load_dataset(folder / name, folder / "images")


def split_stats(records: list[dict]) -> dict[str, dict[str, float]]:
    """Counts per section (action, direction, speed, norm, augmentation) and text sizes."""
    sections: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    turns, answer_words, dialogue_words = [], [], []
    for rec in records:
        conv, meta = rec["conversations"], rec.get("meta", {})
        turns.append(len(conv) // 2)
        words = [len(t["value"].replace("<image>", "").split()) for t in conv]
        dialogue_words.append(sum(words))
        answer_words.extend(words[1::2])
        if "action" in meta:
            a = meta["action"]
            sections["action"][f"{a['direction']}, {a['speed']}"] += 1
            sections["direction"][a["direction"]] += 1
            sections["speed"][a["speed"]] += 1
        for norm in meta.get("norms", []):
            sections["norm"][norm] += 1
        sections["augmentation"][meta.get("augmentation", "none")] += 1
    size = {"samples": len(records), "turns per dialogue": float(np.mean(turns)),
            "words per answer": float(np.mean(answer_words)),
            "words per dialogue": float(np.mean(dialogue_words))}
    return {"size": size, **{k: dict(sorted(v.items())) for k, v in sections.items()}}


def stats_rows(stats: dict[str, dict]) -> list[tuple[str, str, list]]:
    """(section, key, one value per split) for every key seen in any split."""
    rows = []
    sections = list(dict.fromkeys(s for st in stats.values() for s in st))
    for section in sections:
        keys = list(dict.fromkeys(k for st in stats.values() for k in st.get(section, {})))
        for key in keys:
            rows.append((section, key, [st.get(section, {}).get(key, 0) for st in stats.values()]))
    return rows


def _fmt(v) -> str:
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def write_stats(stats: dict[str, dict], md_path: Path, csv_path: Path, extra: list[str] = ()) -> None:
    """The statistics as Markdown (then the ``extra`` lines) and as CSV."""
    names = list(stats)
    rows = stats_rows(stats)
    lines = ["# Dataset statistics", ""]
    for section in dict.fromkeys(r[0] for r in rows):
        lines += [f"## {section}", "", "| " + " | ".join([section, *names]) + " |",
                  "|" + "---|" * (len(names) + 1)]
        lines += ["| " + " | ".join([key, *map(_fmt, vals)]) + " |"
                  for s, key, vals in rows if s == section]
        lines.append("")
    lines += extra
    with atomic_path(md_path) as tmp:
        tmp.write_text("\n".join(lines), encoding="utf-8")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["section", "key", *names])
    writer.writerows([s, k, *map(_fmt, vals)] for s, k, vals in rows)
    with atomic_path(csv_path) as tmp:
        tmp.write_text(buf.getvalue(), encoding="utf-8")


def _image(folder: Path, rec: dict) -> np.ndarray:
    return np.asarray(imaging.open_rgb(folder / "images" / rec["image"]))


def _savefig(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")


def examples_figure(folder: Path, records: list[dict], path: Path, n: int = 3) -> None:
    """Test-set scenes, each with its whole dialogue under the image."""
    import matplotlib.pyplot as plt

    picks = records[:: max(1, len(records) // n)][:n]
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 7.4), gridspec_kw={"height_ratios": [1, 1.55]})
    for col, rec in zip(axes.T, picks):
        col[0].imshow(_image(folder, rec), interpolation="nearest")
        col[0].set_title(rec["id"], fontsize=9)
        kinds = rec.get("meta", {}).get("turn_kinds", [])
        lines = []
        for i in range(0, len(rec["conversations"]), 2):
            q, a = (t["value"].replace("<image>\n", "") for t in rec["conversations"][i:i + 2])
            kind = kinds[i // 2] if i // 2 < len(kinds) else ""
            lines += textwrap.wrap(f"[{kind}] Q: {q}", 58) + textwrap.wrap(f"A: {a}", 58) + [""]
        col[1].text(0, 1, "\n".join(lines), va="top", family="monospace", fontsize=6.2)
        for ax in col:
            ax.set_axis_off()
    fig.suptitle("SNEI-style dataset examples (synthetic scenes; image, then the dialogue)")
    _savefig(fig, path)
    plt.close(fig)


def augmentations_figure(folder: Path, rec: dict, path: Path, seed: int) -> None:
    """One training image under each photometric effect of the augmentation stage."""
    import matplotlib.pyplot as plt

    from socialnav_moe.data.augment import EFFECTS, augment_image

    img = _image(folder, rec)
    panels = [("original", img)] + [(name, augment_image(img, name, seed)) for name in EFFECTS]
    fig, axes = plt.subplots(1, len(panels), figsize=(2.0 * len(panels), 2.4))
    for ax, (name, im) in zip(axes, panels):
        ax.imshow(im, interpolation="nearest")
        ax.set_title(name, fontsize=9)
        ax.set_axis_off()
    _savefig(fig, path)
    plt.close(fig)


def build(original: Path, augmented: Path, out: Path, seed: int, checks: list[Path] = (),
          profile: str = "") -> None:
    from socialnav_moe.report.data_checks import section

    folders = {"original": original, "augmented": augmented}
    splits = {name: _load(folders[src], f) for name, src, f in SPLITS}
    if (folders["original"] / "val.jsonl").exists():           # synthetic data.n_val > 0
        splits["val"] = _load(folders["original"], "val.jsonl")
    extra = section(list(checks), profile) if checks else []
    write_stats({k: split_stats(v) for k, v in splits.items()},
                out / "tables" / "dataset_stats.md", out / "tables" / "dataset_stats.csv", extra)
    examples_figure(original, splits["test"], out / "figures" / "dataset_examples.png")
    augmentations_figure(original, splits["train"][0], out / "figures" / "augmentations.png", seed)


def main(args, ctx) -> None:
    import matplotlib
    matplotlib.use("Agg")

    seed = ctx.settings.augment.seed
    build(Path(args.original), Path(args.augmented), Path(args.out), seed,
          [Path(p) for p in args.checks or []], ctx.profile)
