"""The three places that pin the environment agree, so a fresh install resolves one set."""

import re
import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _pins(lines):
    pins = {}
    for line in lines:
        m = re.fullmatch(r"\s*([A-Za-z0-9_.\-]+)==([^\s;#]+)\s*", line)
        if m:
            pins[m.group(1).lower().replace("_", "-")] = m.group(2)
    return pins


def test_pyproject_envs_and_lock_agree():
    project = _pins(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"])
    env = yaml.safe_load((ROOT / "envs" / "socialnav.yaml").read_text())
    conda = _pins(next(d for d in env["dependencies"] if isinstance(d, dict))["pip"])
    lock = _pins((ROOT / "requirements.lock").read_text().splitlines())
    assert project == conda
    assert len(project) >= 15
    for name, version in project.items():
        assert lock.get(name) == version, name


def test_torchvision_is_never_pinned():
    text = (ROOT / "requirements.lock").read_text() + (ROOT / "pyproject.toml").read_text()
    assert "torchvision" not in text
