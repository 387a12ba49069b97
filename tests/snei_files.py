"""Files the SNEI tests share: the repository root, the hand-written LLaVA fixture, and small
images written to disk (test_snei.py, test_snei_import.py)."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).resolve().parent / "fixtures" / "snei_llava.json"


def write_image(path: Path, fmt: str = "PNG", size=(16, 16), color=(90, 120, 30)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, color).save(path, format=fmt)
    return path
