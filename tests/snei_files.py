"""Files the SNEI tests share: the repository root, the hand-written LLaVA fixture, and small
images written to disk (test_snei.py, test_snei_import.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from PIL import Image

from socialnav_moe.checkout import copy_workflow

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).resolve().parent / "fixtures" / "snei_llava.json"


def write_image(path: Path, fmt: str = "PNG", size=(16, 16), color=(90, 120, 30)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, color).save(path, format=fmt)
    return path


def paper_tree(tmp_path: Path) -> tuple[Path, list[dict]]:
    """A copy of the workflow whose paper profile reads a stand-in SNEI folder (the hand-written
    fixture, small images, 2 test images) and a one-caption LLaVA-558K: ``(SNEI folder, its
    records)``."""
    copy_workflow(ROOT, tmp_path)
    snei = tmp_path / "data" / "SNEI"
    snei.mkdir(parents=True)
    shutil.copyfile(FIXTURE, snei / "snei_llava.json")
    records = json.loads(FIXTURE.read_text(encoding="utf-8"))
    for i, rec in enumerate(records):
        write_image(snei / "images" / rec["image"], color=(40 * i, 80, 120))
    (tmp_path / "config.yaml").write_text((tmp_path / "config.yaml").read_text().replace(
        "n_test: 60 ", "n_test: 2 "), encoding="utf-8")
    corpus = tmp_path / "data" / "LLaVA-Pretrain"      # Step I's caption file, an input of align
    write_image(corpus / "images" / "00000" / "000000001.jpg", fmt="JPEG")
    (corpus / "blip_laion_cc_sbu_558k.json").write_text(json.dumps([{"id": "000000001", "image": "00000/000000001.jpg",
        "conversations": [{"from": "human", "value": "<image>\nDescribe the image."},
                          {"from": "gpt", "value": "a bench"}]}]), encoding="utf-8")
    return snei, records
