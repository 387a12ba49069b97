"""``import-snei``: import the real SNEI (LLaVA-format annotations + image folder) and split it.

The records are read and validated by :func:`socialnav_moe.data.snei.load_dataset`; the test set
is the listed ``test_ids`` or ``n_test`` images drawn with ``split_seed``.
"""

from __future__ import annotations

import random
from pathlib import Path

from socialnav_moe import io
from socialnav_moe.errors import InputError


def _read_test_ids(path: Path, known: dict[str, int]) -> set[str]:
    text = io.read_text(path, missing="test-id file not found",
                        expected="a file of test ids (one per line)")
    ids: dict[str, int] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        tid = line.strip()
        if not tid or tid.startswith("#"):
            continue
        if tid in ids:
            raise InputError(path, f"test id {tid!r} listed twice (also line {ids[tid]})",
                             record=f"line {n}")
        if tid not in known:
            raise InputError(path, f"test id {tid!r} is not in the annotations", record=f"line {n}")
        ids[tid] = n
    if not ids:
        raise InputError(path, "no test ids")
    return set(ids)


def split_records(records: list[dict], n_test: int, split_seed: int,
                  test_ids: set[str] | None = None) -> tuple[list[dict], list[dict]]:
    """(train, test), each in the input order. With ``test_ids`` the test set is those ids;
    else ``n_test`` images drawn with ``random.Random(split_seed)`` (records sharing an image
    stay on one side; SNEI has one record per image, so images = records)."""
    if test_ids is not None:
        test = [r for r in records if r["id"] in test_ids]
    else:
        images = list(dict.fromkeys(r["image"] for r in records))
        chosen = set(random.Random(split_seed).sample(images, n_test))
        test = [r for r in records if r["image"] in chosen]
    test_set = {r["id"] for r in test}
    return [r for r in records if r["id"] not in test_set], test


def import_main(args, ctx) -> int:
    """``import-snei --config --profile --out [--annotations A] [--images I]``."""
    from socialnav_moe.data.snei import copy_images, load_dataset, write_records

    profile, data = ctx.profile, ctx.settings.data
    if data.source != "snei":
        raise InputError(ctx.config_file, f"profile {profile!r} has no data.snei settings "
                         f"(data.source is {data.source!r})", record=f"profiles.{profile}.data")
    settings = data.snei
    annotations = Path(args.annotations or settings.annotations)
    images = Path(args.images or settings.images)
    records = load_dataset(annotations, images, ctx.action_regex)
    for rec in records:
        rec["meta"].setdefault("source_id", rec["id"])
        rec["meta"].setdefault("source", "snei")

    test_ids = None
    if settings.test_ids:
        test_ids = _read_test_ids(Path(settings.test_ids),
                                  {r["id"]: i for i, r in enumerate(records)})
    else:
        n_test, n_images = settings.n_test, len({r["image"] for r in records})
        if n_test >= n_images:
            raise InputError(ctx.config_file, f"n_test {n_test} leaves no training images "
                             f"({annotations} has {n_images})",
                             record=f"profiles.{profile}.data.snei.n_test")
    train, test = split_records(records, settings.n_test, settings.split_seed, test_ids)
    if not train:
        raise InputError(settings.test_ids, "every record is a test id: no training records")

    out = Path(args.out)
    with io.atomic_path(out, is_dir=True) as tmp:
        copy_images(records, images, tmp / "images")
        write_records(tmp / "train.jsonl", train)
        write_records(tmp / "test.jsonl", test)
    print(f"import-snei: {len(train)} train + {len(test)} test records "
          f"({len({r['image'] for r in records})} images) -> {out}")
    return 0
