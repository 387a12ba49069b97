"""The whole report on a fake results tree: CLI, files, page references, MLflow artifacts,
missing inputs, one-table builds, and a headless Chromium screenshot of the page."""

import os
import shutil
import subprocess

import pytest
import report_fake as RF

from socialnav_moe import cli, config, plan, tracking
from socialnav_moe.report import page

TABLES = [f"{k}.{ext}" for k in (*RF.ABLATIONS, "claims", "learning", "rft_effect") for ext in ("md", "csv", "tex")]
FIGURES = ["claims.png", "outputs.png", "rft.png", "failures.png", "routing.png", "training_curves.png"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        mp.setattr(tracking, "git_commit", lambda: "0123abc-test")
        cfg_path, cfg = RF.build_tree(root)
        tracking.init_store([RF.PROFILE])
        RF.log_training_runs(cfg)
        rc = cli.main(["report", "--config", str(cfg_path), "--profile", RF.PROFILE, "--out", "reports/smoke"])
        yield root, rc, cfg_path, cfg


def test_report_writes_every_table_figure_and_the_page(built):
    root, rc, _, _ = built
    out = root / "reports" / "smoke"
    assert rc == 0
    for name in TABLES:
        assert (out / "tables" / name).stat().st_size > 0, name
    for name in FIGURES:
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    html = (out / "index.html").read_text()
    assert "0123abc-test" in html and "profile" in html and "Main metric: <b>SMS</b>" in html
    assert "GPT-4o (reported by the paper)" in html and "Claude (reported by the paper)" not in html
    t2 = (out / "tables" / "table2_accuracy.md").read_text()
    assert "| SFT only (no RFT, no MoE) | - |" in t2 and "| Claude | - | -0.233 |" in t2
    blank = next(line for line in t2.splitlines() if line.startswith("| SocialNav-MoE fed blank images |"))
    assert "0.125 ± 0.000" in blank
    for key in RF.ABLATIONS:
        assert f'id="{key}"' in html
    assert not list(out.rglob(".*.tmp"))


def test_learning_and_rft_effect_tables_follow_the_inputs(built):
    import csv

    root, _, _, _ = built
    tables = root / "reports" / "smoke" / "tables"
    learning = {r["Model"]: r for r in csv.DictReader(open(tables / "learning.csv"))}
    assert float(learning["Constant answer (training majority)"]["action_accuracy_mean"]) == 0.2
    assert float(learning["Linear probe on the pretrained siglip tower"]["probe_action_accuracy_mean"]) == 0.35
    lm = learning["Pretrained phi language model alone (text)"]
    assert float(lm["truth_history_action_accuracy_mean"]) == 0.55 and lm["action_accuracy_mean"] == ""
    final = learning["SocialNav-MoE (final recipe)"]
    jitter = [0.004 * (s - 1) for s in RF.SEEDS]                 # metrics_for: 0.8 + jitter
    assert float(final["truth_history_action_accuracy_mean"]) == pytest.approx(0.8 + sum(jitter) / 3, abs=1e-3)
    assert float(learning["SocialNav-MoE fed blank images"]["action_accuracy_mean"]) == 0.125
    rft = list(csv.DictReader(open(tables / "rft_effect.csv")))
    final_rft = next(r for r in rft if r["RFT"] == "GSPO+SSR")    # rft.json: ssr 0.4 -> 0.45
    assert (float(final_rft["own_before_mean"]), float(final_rft["own_after_mean"])) == pytest.approx((0.4, 0.45))
    assert float(final_rft["hard_before_mean"]) == pytest.approx(0.11, abs=1e-3)   # 0.1 + seed / 100
    assert float(final_rft["spread_mean"]) == pytest.approx(0.6, abs=1e-3)
    assert any("dataset original" in r["RFT"] for r in rft)       # table II's other RFT run


def test_page_references_only_existing_files(built):
    root, _, _, _ = built
    out = root / "reports" / "smoke"
    html = (out / "index.html").read_text()
    refs = page.referenced_files(html)
    assert {f"figures/{f}" for f in FIGURES} | {"figures/dataset_examples.png", "figures/augmentations.png"} <= set(refs)
    assert {f"tables/{t}" for t in TABLES} <= set(refs)
    for ref in refs:
        assert not ref.startswith("/") and (out / ref).is_file(), ref
    assert "<td>samples</td>" in html  # the dataset statistics table, converted


def test_claims_follow_the_crafted_numbers(built):
    root, _, _, _ = built
    claims = (root / "reports/smoke/tables/claims.csv").read_text().splitlines()
    verdicts = {line.split(",")[0]: line.rsplit(",", 1)[1] for line in claims[1:]}
    # the fake tree: RFT +0.05, augmented +0.03, top-1 +0.04 over top-2, seed spread 0.008
    assert verdicts["rft_helps"] == "agrees"
    assert verdicts["augmented_beats_original"] == "agrees"
    assert verdicts["top1_beats_topk"] == "agrees"
    assert verdicts["beats_large_vlms"] == "inconclusive"       # GPT-4o / Claude not run
    assert verdicts["siglip_beats_clip"] == "inconclusive"      # CLIP not in the fake config
    md = (root / "reports/smoke/tables/claims.md").read_text()
    rft = next(line for line in md.splitlines() if line.startswith("| rft_helps"))
    assert "| +0.050 [+0.050, +0.050] |" in rft                  # RFT: the same scenes, paired


def test_report_is_logged_to_mlflow(built):
    root, _, _, _ = built
    from mlflow.tracking import MlflowClient
    client = MlflowClient(tracking_uri=f"sqlite:///{root / 'results' / 'mlflow.db'}")
    exp = client.get_experiment_by_name(tracking.experiment_name(RF.PROFILE))
    runs = client.search_runs([exp.experiment_id], filter_string="tags.rule = 'report'")
    assert len(runs) == 1 and runs[0].data.metrics["claims_agrees"] >= 3
    names = {a.path for a in client.list_artifacts(runs[0].info.run_id, "report")}
    assert {"report/index.html", "report/tables", "report/figures"} <= names


def test_training_curves_read_from_mlflow(built):
    root, _, _, cfg = built
    from socialnav_moe.report.curves import read_curves
    curves, note = read_curves(RF.PROFILE, config.final_recipe(cfg), RF.SEEDS,
                               uri=f"sqlite:///{root / 'results' / 'mlflow.db'}")
    assert note == "" and list(curves) == ["align loss", "sft loss", "rft reward", "rft kl", "moeft loss"]
    assert sorted(curves["sft loss"]) == ["0", "1", "2"] and curves["sft loss"]["1"][0] == (0, pytest.approx(3.1))
    assert curves["rft reward"]["0"][-1] == (4, pytest.approx(0.7))  # GSPO: the reward, not its loss
    missing, why = read_curves(RF.PROFILE, config.final_recipe(cfg), RF.SEEDS, uri="sqlite:////nonexistent/x/y.db")
    assert missing == {} and why


def test_one_table_needs_only_its_metrics(built, tmp_path, monkeypatch):
    root, _, cfg_path, cfg = built
    monkeypatch.chdir(root)
    needed = plan.required_inputs(plan.Study.of(cfg, RF.PROFILE), tmp_path, ["table4_topk"])
    assert needed and all(p.name == "metrics.json" for p in needed)
    assert len(needed) == 2 * len(RF.SEEDS)
    rc = cli.main(["report", "--config", str(cfg_path), "--profile", RF.PROFILE, "--out", str(tmp_path),
                   "--tables", "table4_topk"])
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "tables").iterdir()) == ["table4_topk.csv", "table4_topk.md",
                                                                       "table4_topk.tex"]
    assert not (tmp_path / "index.html").exists()


def test_missing_input_is_one_line_and_exit_2(built, tmp_path, monkeypatch, capsys):
    root, _, cfg_path, cfg = built
    work = tmp_path / "w"
    shutil.copytree(root / "results", work / "results", ignore=shutil.ignore_patterns("mlflow.db", "mlartifacts"))
    shutil.copytree(root / "reports", work / "reports")
    monkeypatch.chdir(work)
    gone = config.run_dir(RF.PROFILE, config.final_recipe(cfg), 1) / "predictions.jsonl"
    gone.unlink()
    rc = cli.main(["report", "--config", str(cfg_path), "--profile", RF.PROFILE, "--out", "reports/new"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(gone) in err[0] and err[0].startswith("error:")
    assert not (work / "reports" / "new").exists()
    rc = cli.main(["report", "--config", str(cfg_path), "--profile", RF.PROFILE, "--out", "reports/new",
                   "--tables", "table99"])
    assert rc == 2 and "unknown table" in capsys.readouterr().err


def test_markdown_to_html_tables_and_headings():
    out = page.markdown_to_html("# Title\n\n| a | b |\n|---|---|\n| 1 | <2> |\n\ntext")
    assert "<h3>Title</h3>" in out and "<th>a</th>" in out and "<td>&lt;2&gt;</td>" in out and "<p>text</p>" in out


def _chromium():
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        if os.environ.get("CI", "").lower() in ("true", "1", "yes"):
            pytest.fail("CI is set but `chromium` is not on PATH (apt-get install -y chromium)")
        pytest.skip("chromium not installed")
    return path


def test_page_screenshot_is_not_blank(built, tmp_path):
    import numpy as np
    from PIL import Image

    browser = _chromium()
    root, _, _, _ = built
    shot = tmp_path / "page.png"
    url = (root / "reports" / "smoke" / "index.html").resolve().as_uri()
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    "--user-data-dir=" + str(tmp_path / "profile"), "--window-size=1280,2000",
                    f"--screenshot={shot}", url], check=True, capture_output=True, timeout=180)
    with Image.open(shot) as im:
        pixels = np.asarray(im.convert("L"), dtype=float)
    assert pixels.shape == (2000, 1280)
    assert pixels.std() > 10          # text, tables and figures, not a blank page
    assert (pixels < 128).mean() > 0.01
