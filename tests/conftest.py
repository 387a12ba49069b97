import os

# Small, deterministic CPU runs: one thread per test process.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


import copy  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory):
    """The smoke profile's synthetic train/test set (no pretraining corpus), made once."""
    from socialnav_moe import config
    from socialnav_moe.data import synth

    root = tmp_path_factory.mktemp("smoke-data")
    settings = copy.deepcopy(config.profile_settings(config.load(CONFIG), "smoke"))
    synth.generate(settings, root / "data", None, workers=1)
    return root / "data"
