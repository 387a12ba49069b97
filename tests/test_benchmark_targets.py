"""benchmarks/targets.py: issue 14's items read from a (fake) run, each able to fail."""

import json
import shutil

import pytest
import report_fake as RF
from conftest import benchmark_module

from socialnav_moe import config


@pytest.fixture(scope="module")
def T():
    with benchmark_module("targets") as mod:
        yield mod


@pytest.fixture()
def tree(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg_path, cfg = RF.build_tree(tmp_path)
    res = tmp_path / "bench"
    res.mkdir()
    for name in ("visibility.json", "stated_facts.json"):
        shutil.copy(RF.ROOT / "benchmarks" / "results" / name, res / name)
    final = config.final_recipe(cfg)
    align = tmp_path / config.results_root(RF.PROFILE) / final.backbone / "align"
    align.mkdir(parents=True)
    (align / "metrics.json").write_text(json.dumps({"action_accuracy": 0.0}))
    (res / f"dag_{RF.PROFILE}.json").write_text(json.dumps(
        {"wall_seconds": 9000.0, "clean": True, "git_commit": "abcdef0", "parts": [{}, {}]}))
    return tmp_path, cfg_path, cfg, res


def _run(T, tree):
    root, cfg_path, _, res = tree
    out = T.main(["--config", str(cfg_path), "--profile", RF.PROFILE, "--results", str(res),
                  "--out", str(root / "t.json")])
    assert json.loads((root / "t.json").read_text())["rows"] == out["rows"]
    return {r["item"]: r for r in out["rows"]}


def test_items_from_a_run(T, tree, capsys):
    rows = _run(T, tree)
    assert rows["1. visibility"]["holds"] is True and rows["1. stated facts"]["holds"] is True
    # report_fake: action accuracy 0.5 + 0.004 (seed - 1): mean 0.5, below 0.6
    assert rows["2. final recipe"]["value"] == "0.500 (0.496, 0.500, 0.504)"
    assert rows["2. final recipe"]["holds"] is False
    assert rows["2. blank images"]["holds"] is True                       # 0.125 on every seed
    assert rows["2. SFT only vs Step I only"]["value"] == "0.500 against 0.000"
    assert rows["5. time"]["holds"] is False and "2.50 h" in rows["5. time"]["value"]
    assert "4. paired intervals" in rows and "| 5. time |" in capsys.readouterr().out


def test_each_item_can_fail(T, tree):
    root, _, cfg, res = tree
    final = config.final_recipe(cfg)
    for seed in RF.SEEDS:
        blank = root / config.run_dir(RF.PROFILE, final, seed) / config.BLANK_IMAGES / "metrics.json"
        blank.write_text(json.dumps({"action_accuracy": 0.3 if seed == 2 else 0.1}))
    vis = json.loads((res / "visibility.json").read_text())
    next(iter(vis["facts"].values()))["accuracy"] = 0.85
    (res / "visibility.json").write_text(json.dumps(vis))
    rows = _run(T, tree)
    assert rows["2. blank images"]["holds"] is False and rows["1. visibility"]["holds"] is False


def test_rft_needs_every_prompt_and_a_spread(T, tree):
    root, _, cfg, _ = tree
    train = root / config.results_root(RF.PROFILE) / "data"
    for ds in ("original", "augmented"):
        (train / ds).mkdir(parents=True, exist_ok=True)
        (train / ds / "train.jsonl").write_text("{}\n" * 4)
    rft_files = list(root.rglob("rft.json"))
    for prompts in (4, 3):
        for f in rft_files:
            d = json.loads(f.read_text())
            f.write_text(json.dumps({**d, "prompts": prompts, "settings": {"epochs": 1},
                                     "groups_with_reward_spread": 0.6}))
        assert _run(T, tree)["3. RFT"]["holds"] is (prompts == 4)


def test_moe_divergence_from_table4(T, tree):
    root, _, cfg, _ = tree
    for recipe in config.table_recipes(cfg)["table4_topk"]:
        for seed in RF.SEEDS:
            p = root / config.run_dir(RF.PROFILE, recipe, seed) / "metrics.json"
            d = json.loads(p.read_text())
            p.write_text(json.dumps({**d, "expert_divergence": 0.1 if recipe.top_k == 1 else 0.05,
                                     "routing_entropy": 1.2}))
    row = _run(T, tree)["3. MoE fine-tuning"]
    assert row["holds"] is True and row["value"].startswith("divergence top-1 0.100-0.100")
