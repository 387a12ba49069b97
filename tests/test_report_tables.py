"""The reproduced tables: across-seed CI math, bold bests, paper matching, the three formats."""

import csv
import io
import math

import pytest

from socialnav_moe import plan
from socialnav_moe.config import Recipe
from socialnav_moe.report import formats, inputs, stats
from socialnav_moe.report.tables import SPECS, build_table

T975_DF2 = 4.302652729911275  # t(0.975, 2), from a printed table


def _recipe(**kw):
    base = dict(slm="phi", vision="siglip", vision_frozen=True, turns="multi", dataset="augmented",
                rft="none", experts=4, top_k=1)
    return Recipe(**{**base, **kw})


def test_ci_of_three_seeds_by_hand():
    xs = [0.50, 0.52, 0.57]
    s = stats.summarize(xs)
    mean = sum(xs) / 3
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / 2)
    half = T975_DF2 * sd / math.sqrt(3)
    assert s.n == 3 and s.mean == pytest.approx(mean)
    assert s.lo == pytest.approx(mean - half) and s.hi == pytest.approx(mean + half)
    assert s.half == pytest.approx(half)


def test_ci_matches_scipy():
    sp = pytest.importorskip("scipy.stats")
    xs = [0.41, 0.44, 0.40, 0.47, 0.43]
    s = stats.summarize(xs)
    lo, hi = sp.t.interval(0.95, len(xs) - 1, loc=sp.tmean(xs), scale=sp.sem(xs))
    assert (s.lo, s.hi) == (pytest.approx(lo), pytest.approx(hi))


def test_fallback_t_table_matches_scipy():
    sp = pytest.importorskip("scipy.stats")
    for df, value in enumerate(stats._T975, start=1):
        assert value == pytest.approx(sp.t.ppf(0.975, df), abs=1e-8)


def test_one_seed_has_no_ci_and_missing_values_are_skipped():
    s = stats.summarize([0.5, None, float("nan")])
    assert s.n == 1 and s.mean == 0.5 and not s.has_ci and s.half is None
    assert formats.cell_text(s, ".3f", "md") == "0.500 (CI n/a)"
    assert stats.summarize([None]) is None
    assert formats.cell_text(None, ".3f", "tex") == "--"


def test_a_cell_with_fewer_seeds_than_the_profile_says_how_many():
    two = stats.summarize([0.5, float("nan"), 0.7])
    assert formats.cell_text(two, ".3f", "md", n_seeds=3) == f"0.600 ± {two.half:.3f} (n=2)"
    three = stats.summarize([0.5, 0.6, 0.7])
    assert formats.cell_text(three, ".3f", "md", n_seeds=3) == f"0.600 ± {three.half:.3f}"
    assert formats.cell_text(stats.summarize([0.5]), ".3f", "md", n_seeds=3) == "0.500 (n=1)"
    assert formats.cell_text(stats.summarize([0.5]), ".3f", "md", n_seeds=1) == "0.500 (CI n/a)"
    assert formats.cell_text(three, ".3f", "md", n_seeds=3, seeded=False) == "0.600"


def test_counts_read_with_units():
    assert [stats.format_value(v, "count") for v in (645_123, 2.781e9, 12, 5.74e9, 3.3e6)] == \
        ["645K", "2.78B", "12", "5.74B", "3.3M"]
    assert stats.best_rows([5.74e9, 645_000, 645_400], "low", "count") == {1, 2}


def test_best_rows_direction_and_displayed_ties():
    assert stats.best_rows([0.1, 0.3, 0.2], "high") == {1}
    assert stats.best_rows([0.1, 0.3, 0.2], "low") == {0}
    assert stats.best_rows([0.5231, None, 0.5229], "high") == {0, 2}  # both show 0.523
    assert stats.best_rows([0.5, 0.4], None) == set()
    assert stats.best_rows([None, None], "high") == set()


def _runs(sms, seeds=3, **extra):
    return [{"sms": sms + 0.01 * (s - 1), "bertscore_p": 0.4, "collision_rate": extra.get("collision", 0.1)}
            for s in range(seeds)]


def test_table_rows_match_paper_and_bold_best():
    spec = SPECS["table4_topk"]
    paper = inputs.paper_results()["table4_topk"]
    rows = [_recipe(top_k=1), _recipe(top_k=2)]
    runs = {rows[0]: _runs(0.50, collision=0.2), rows[1]: _runs(0.55, collision=0.05)}
    t = build_table(spec, paper, rows, runs, "smoke", 3)
    first, second = t.rows[:2]
    assert first.labels == ["4", "1"] and first.paper["sms"] == 0.523  # the paper's e4k1 row
    assert second.paper["sms"] == 0.475
    assert first.ours["sms"].mean == pytest.approx(0.50)
    sms_ours = next(c for c in t.columns if c.id == "sms:ours")
    sms_paper = next(c for c in t.columns if c.id == "sms:paper")
    coll = next(c for c in t.columns if c.id == "collision_rate:ours")
    assert (1, sms_ours.id) in t.bold and (0, sms_ours.id) not in t.bold     # ours: higher wins
    assert (0, sms_paper.id) in t.bold                                      # paper: its best (e4k1)
    assert (1, coll.id) in t.bold and (0, coll.id) not in t.bold            # lower is better
    # the paper rows the config does not run stay, marked
    assert len(t.rows) == 10 and t.rows[-1].labels[-1].endswith("(not run)")
    assert all(r.ours["sms"] is None for r in t.rows[2:])
    # columns absent from every metrics.json are left out
    assert not any(c.metric.key == "fps" for c in t.columns)
    assert not any(c.metric.key == "group_cut_rate" for c in t.columns)


def test_outside_models_are_reported_values_unless_given():
    paper = inputs.paper_results()["table2_accuracy"]
    r = _recipe(rft="gspo-ssr")
    t = build_table(SPECS["table2_accuracy"], paper, [r], {r: _runs(0.5)}, "smoke", 3)
    gpt = t.find({"model": "GPT-4o"})
    assert gpt.labels[0] == "GPT-4o (reported by the paper)" and gpt.ours["sms"] is None
    assert gpt.paper["sms"] == 0.376
    t2 = build_table(SPECS["table2_accuracy"], paper, [r], {r: _runs(0.5)}, "smoke", 3,
                     extra={"GPT-4o": _runs(0.3), "SFT only": _runs(0.45)})
    gpt2 = t2.find({"model": "GPT-4o"})
    assert gpt2.labels[0] == "GPT-4o" and gpt2.ours["sms"].mean == pytest.approx(0.3)
    assert t2.find({"model": "SFT only"}).paper["sms"] is None
    assert t2.find({"dataset": "augmented"}).paper["sms"] == 0.551


def test_efficiency_table_scales_parameters_to_billions():
    paper = inputs.paper_results()["table1_efficiency"]
    r = _recipe(rft="gspo-ssr")
    runs = {r: [{"params_total": 5.0e6, "params_active": 2.0e6, "fps": f} for f in (10.0, 11.0, 12.0)]}
    t = build_table(SPECS["table1_efficiency"], paper, [r], runs, "smoke", 3)
    ours = t.find({"slm": "phi"})
    assert ours.ours["params_total"].mean == pytest.approx(5.0e6)
    assert ours.paper["params_total"] == pytest.approx(5.74e9) and ours.paper["fps"] == 1.709
    md = formats.to_markdown(t)
    assert "| **5.74B** | **5M** | **2M** |" in md   # counts with units; no interval: seeds cannot vary it
    assert "11.000 ± 2.484" in md
    assert "Claude (reported by the paper)" in md
    assert "batch size 1 after a warm-up, on unrecorded hardware" in t.caption
    hw = {"device_name": "x86_64", "processor": "x86_64", "device": "cpu", "cpu_count": 2, "torch_threads": 1}
    runs[r][0]["system"] = {"hardware": hw}
    t = build_table(SPECS["table1_efficiency"], paper, [r], runs, "smoke", 3)
    assert "on x86_64 (cpu, 2 cores, 1 torch thread(s); other jobs may share it), beside the paper's GPU" \
        in t.caption


def _table():
    paper = inputs.paper_results()["table3_slm"]
    rows = [_recipe(slm="phi"), _recipe(slm="qwen")]
    return build_table(SPECS["table3_slm"], paper, rows, {rows[0]: _runs(0.5), rows[1]: _runs(0.6, seeds=1)},
                       "smoke", 3)


def test_latex_is_booktabs_with_bold_and_pairs():
    tex = formats.to_latex(_table())
    for rule in (r"\toprule", r"\midrule", r"\bottomrule", r"\cmidrule(lr){2-3}"):
        assert rule in tex
    assert r"\multicolumn{2}{c}{SMS}" in tex and r"\textbf{0.523}" in tex
    assert r"$\pm$" in tex and "(n=1)" in tex
    assert r"\begin{tabular}{lcc" in tex
    assert tex.count(r"\\") == 2 + 3  # two header rows, three body rows (phi, qwen, stablelm not run)


def test_markdown_and_csv():
    t = _table()
    md = formats.to_markdown(t)
    assert "| SLM | BERTScore-P (paper) | BERTScore-P (ours) |" in md
    assert "**0.590 (n=1)**" in md               # qwen's single seed (of 3) is the best SMS
    rows = list(csv.DictReader(io.StringIO(formats.to_csv(t))))
    phi = rows[0]
    assert phi["SLM"] == "Phi-2" and float(phi["sms_paper"]) == 0.523 and phi["sms_n"] == "3"
    s = stats.summarize([0.49, 0.50, 0.51])
    assert float(phi["sms_ci_low"]) == pytest.approx(s.lo) and float(phi["sms_ci_high"]) == pytest.approx(s.hi)
    assert rows[1]["sms_ci_low"] == "" and rows[1]["sms_n"] == "1"
    assert rows[2]["sms_mean"] == ""             # stablelm: not run


def test_write_table_is_atomic_and_keeps_identical_files(tmp_path):
    t = _table()
    paths = formats.write_table(t, tmp_path)
    assert sorted(p.name for p in paths) == ["table3_slm.csv", "table3_slm.md", "table3_slm.tex"]
    before = {p: p.stat().st_mtime_ns for p in paths}
    formats.write_table(t, tmp_path)
    assert {p: p.stat().st_mtime_ns for p in paths} == before
    assert not list(tmp_path.glob(".*tmp"))


def test_table_seeds_run_a_table_with_the_first_n_seeds(tmp_path):
    from conftest import CONFIG

    from socialnav_moe import config

    cfg = config.load(CONFIG)
    cfg["profiles"]["tiny"]["seeds"] = [0, 1, 2]
    cfg["profiles"]["tiny"]["table_seeds"] = {"table4_topk": 1, "table7_rft": 2}
    study = plan.Study.of(cfg, "tiny")
    final = study.final
    only_t4 = next(r for r in study.tables["table4_topk"] if r.top_k == 2 and r.experts == 4)
    only_t7 = next(r for r in study.tables["table7_rft"] if r.rft == "dpo")
    assert study.seeds_of("table4_topk") == (0,) and study.seeds_of("table1_efficiency") == (0, 1, 2)
    assert study.recipe_seeds(only_t4) == (0,) and study.recipe_seeds(only_t7) == (0, 1)
    assert study.recipe_seeds(final) == (0, 1, 2)            # the final recipe runs every seed
    # the RFT figure's other arm runs at least the first seed where no table lists it
    only_t1 = plan.Study.of({**cfg, "ablations": {"table1_efficiency": cfg["ablations"]["table1_efficiency"]}}, "tiny")
    assert plan.no_rft(final) not in only_t1.recipes and only_t1.recipe_seeds(plan.no_rft(final)) == (0,)
    paths = plan.required_inputs(study, tmp_path, ["table4_topk"])
    assert paths == [study.run(r, s) / plan.METRICS for r in study.tables["table4_topk"]
                     for s in study.recipe_seeds(r)]
    assert study.run(only_t4, 0) / plan.METRICS in paths       # a Table IV-only recipe: seed 0
    assert study.run(only_t4, 1) / plan.METRICS not in paths
    # a table waits for every seed that load_runs reads: the final recipe in Table VII, all three
    # (the tiny DAG once ran report_table table7_rft before seed 1 of the final recipe existed)
    t7 = plan.required_inputs(study, tmp_path, ["table7_rft"])
    assert {study.run(final, s) / plan.METRICS for s in (0, 1, 2)} <= set(t7)
    assert study.run(only_t7, 2) / plan.METRICS not in t7
    runs = {final: [{"seed": s} for s in (0, 1, 2)], only_t7: [{"seed": 0}, {"seed": 1}]}
    assert inputs.table_runs(study, "table7_rft", runs) == {final: [{"seed": 0}, {"seed": 1}],
                                                           only_t7: [{"seed": 0}, {"seed": 1}]}
    bad = dict(cfg, profiles={**cfg["profiles"], "tiny": {**cfg["profiles"]["tiny"], "table_seeds": {"x": 0}}})
    with pytest.raises(config.ConfigError):
        config.validate(bad)
