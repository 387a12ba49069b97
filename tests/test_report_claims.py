"""Verdict logic of the claims table on crafted numbers."""

import pytest

from socialnav_moe.config import Recipe
from socialnav_moe.report import claims as C
from socialnav_moe.report import inputs
from socialnav_moe.report.stats import Summary
from socialnav_moe.report.tables import SPECS, build_table


def S(mean, half, n=3):
    return Summary(mean, mean - half, mean + half, n)


def test_compare_agrees_disagrees_inconclusive():
    assert C.compare(S(0.60, 0.01), S(0.50, 0.01)) == C.AGREES
    assert C.compare(S(0.50, 0.01), S(0.60, 0.01)) == C.DISAGREES
    assert C.compare(S(0.55, 0.03), S(0.52, 0.03)) == C.INCONCLUSIVE   # intervals overlap
    assert C.compare(S(0.52, 0.03), S(0.55, 0.03)) == C.INCONCLUSIVE   # reversed but overlapping
    one = Summary(0.9, None, None, 1)
    assert C.compare(one, S(0.1, 0.01)) == C.INCONCLUSIVE               # one seed: no CI
    assert C.compare(S(0.5, 0.01), None) == C.INCONCLUSIVE              # not run


def test_touching_intervals_overlap():
    # [0.625, 0.875] meets [0.375, 0.625] (exact in binary)
    assert C.compare(S(0.75, 0.125), S(0.5, 0.125)) == C.INCONCLUSIVE


def test_combine():
    assert C.combine([C.AGREES, C.AGREES]) == C.AGREES
    assert C.combine([C.AGREES, C.INCONCLUSIVE]) == C.INCONCLUSIVE
    assert C.combine([C.AGREES, C.DISAGREES, C.INCONCLUSIVE]) == C.DISAGREES
    assert C.combine([]) == C.INCONCLUSIVE


def test_every_claim_of_the_paper_has_a_rule_on_a_known_table():
    for claim in inputs.paper_results()["claims"]:
        rules = C.RULES[claim["id"]]
        assert rules and all(r.table == claim["table"] and r.table in SPECS for r in rules)


def _recipe(**kw):
    base = dict(slm="phi", vision="siglip", vision_frozen=True, turns="multi", dataset="augmented",
                rft="none", experts=4, top_k=1)
    return Recipe(**{**base, **kw})


def _tables(sms: dict, seeds=3, spread=0.01):
    """table9 with crafted SMS per (rft, turns)."""
    paper = inputs.paper_results()["table9_turns"]
    recipes = [_recipe(rft=r, turns=t) for r, t in sms]
    runs = {rec: [{"sms": sms[(rec.rft, rec.turns)] + spread * (s - (seeds - 1) / 2)} for s in range(seeds)]
            for rec in recipes}
    return {"table9_turns": build_table(SPECS["table9_turns"], paper, recipes, runs, "smoke", seeds)}


CLAIMS = {c["id"]: c for c in inputs.paper_results()["claims"]}


@pytest.mark.parametrize("sms, multi, rft", [
    ({("none", "multi"): 0.50, ("none", "single"): 0.40, ("gspo-ssr", "multi"): 0.60, ("gspo-ssr", "single"): 0.45},
     C.AGREES, C.AGREES),
    ({("none", "multi"): 0.50, ("none", "single"): 0.60, ("gspo-ssr", "multi"): 0.60, ("gspo-ssr", "single"): 0.45},
     C.DISAGREES, C.AGREES),
    ({("none", "multi"): 0.50, ("none", "single"): 0.505, ("gspo-ssr", "multi"): 0.40, ("gspo-ssr", "single"): 0.30},
     C.INCONCLUSIVE, C.DISAGREES),
])
def test_claims_on_crafted_tables(sms, multi, rft):
    tables = _tables(sms)
    assert C.evaluate(CLAIMS["multi_beats_single"], tables).verdict == multi
    assert C.evaluate(CLAIMS["rft_helps"], tables).verdict == rft


def test_one_seed_is_inconclusive_and_grid_shows_numbers():
    sms = {("none", "multi"): 0.50, ("none", "single"): 0.40, ("gspo-ssr", "multi"): 0.60, ("gspo-ssr", "single"): 0.45}
    res = C.evaluate(CLAIMS["rft_helps"], _tables(sms, seeds=1))
    assert res.verdict == C.INCONCLUSIVE and "one seed" in res.outcomes[0].why
    grid = C.claims_grid([res, C.evaluate(CLAIMS["phi_best_slm"], _tables(sms))])
    row = grid.rows[0]
    v = grid.headers.index("verdict")
    assert row[0] == "rft_helps" and row[-1] == C.INCONCLUSIVE and row[v].startswith(C.INCONCLUSIVE)
    assert row[3] == "0.551 vs 0.523 (+5.4%)"                 # the paper's numbers, from its table
    assert row[4] == "0.600 (CI n/a) vs 0.500 (CI n/a)" and row[5] == "—"
    phi = [r for r in grid.rows if r[0] == "phi_best_slm"]
    assert len(phi) == 2 and phi[0][1] and not phi[1][1]      # one row per comparison, the claim's text once
    assert all(r[-1] == C.INCONCLUSIVE and "row not in the table" in r[v] for r in phi)
    assert "SMS" in grid.caption and r"\toprule" in grid.latex()


def test_outside_models_without_metrics_are_inconclusive():
    paper = inputs.paper_results()["table2_accuracy"]
    r = _recipe(rft="gspo-ssr")
    runs = {r: [{"sms": 0.9 + 0.001 * s} for s in range(3)]}
    t = {"table2_accuracy": build_table(SPECS["table2_accuracy"], paper, [r], runs, "smoke", 3)}
    res = C.evaluate(CLAIMS["beats_large_vlms"], t)
    assert res.verdict == C.INCONCLUSIVE and "no reproduced result" in res.outcomes[0].why
    t2 = {"table2_accuracy": build_table(SPECS["table2_accuracy"], paper, [r], runs, "smoke", 3,
                                         extra={"GPT-4o": [{"sms": 0.3 + 0.001 * s} for s in range(3)],
                                                "Claude": [{"sms": 0.95 + 0.001 * s} for s in range(3)]})}
    res2 = C.evaluate(CLAIMS["beats_large_vlms"], t2)
    assert [o.verdict for o in res2.outcomes] == [C.AGREES, C.DISAGREES] and res2.verdict == C.DISAGREES


def _scene_scores(shift: dict, n=200, seeds=3, noise=0.2):
    """Per-scene SMS of each recipe: a shared scene effect (large) plus the recipe's shift and a
    little noise; exact-action hits likewise."""
    import random

    rng = random.Random(0)
    scene = {s: {f"t{i}": rng.random() for i in range(n)} for s in range(seeds)}
    table = {}
    for key, d in shift.items():
        table[key] = {"sms": {s: {k: v + d + rng.gauss(0, noise * 0.1) for k, v in scene[s].items()}
                              for s in range(seeds)},
                      "action": {s: {k: int(v + d > 0.5) for k, v in scene[s].items()} for s in range(seeds)}}
    return lambda recipe, metric: table[(recipe.rft, recipe.turns)][metric]


def test_paired_comparison_decides_where_intervals_over_seeds_overlap():
    shift = {("gspo-ssr", "multi"): 0.03, ("none", "multi"): 0.0}
    tables = _tables({k: 0.5 + v for k, v in shift.items()}, spread=0.2)   # seeds spread widely
    unpaired = C.evaluate(CLAIMS["rft_helps"], tables)
    assert unpaired.verdict == C.INCONCLUSIVE                                # t-intervals overlap
    res = C.evaluate(CLAIMS["rft_helps"], tables, scenes=_scene_scores(shift))
    (o,) = res.outcomes
    assert res.verdict == C.AGREES and o.paired["sms"].lo > 0 and o.paired["sms"].half < 0.05
    assert o.paired["action"] is not None
    worse = C.evaluate(CLAIMS["rft_helps"], tables, scenes=_scene_scores({("gspo-ssr", "multi"): -0.03,
                                                                          ("none", "multi"): 0.0}))
    assert worse.verdict == C.DISAGREES
    same = C.evaluate(CLAIMS["rft_helps"], tables, scenes=_scene_scores({("gspo-ssr", "multi"): 0.0,
                                                                         ("none", "multi"): 0.0}))
    assert same.verdict == C.INCONCLUSIVE and "contains 0" in same.outcomes[0].why
    grid = C.claims_grid([res])
    assert grid.rows[0][4].startswith("+0.03") and grid.rows[0][5].startswith(("+", "-"))
    assert len(grid.rows[0][4]) < 30                           # a short line: +0.030 [+0.0xx, +0.0xx]


def test_the_forest_plot_has_a_row_per_comparison_with_its_interval(tmp_path):
    from socialnav_moe.report import forest

    shift = {("gspo-ssr", "multi"): 0.03, ("none", "multi"): 0.0}
    tables = _tables({k: 0.5 + v for k, v in shift.items()}, spread=0.2)
    paired = C.evaluate(CLAIMS["rft_helps"], tables, scenes=_scene_scores(shift))
    unpaired = C.evaluate(CLAIMS["phi_best_slm"], tables)
    rows = forest.forest_rows([paired, unpaired])
    assert [r["verdict"] for r in rows] == [C.AGREES, C.INCONCLUSIVE, C.INCONCLUSIVE]
    diff, lo, hi = rows[0]["diffs"]["sms"]
    assert lo < diff < hi and lo > 0 and rows[0]["diffs"]["action"] is not None
    assert rows[0]["paper"] == pytest.approx(0.551 - 0.523)   # the paper's own SMS difference
    assert rows[1]["diffs"]["sms"] is None and "not paired" in rows[1]["label"]
    out = tmp_path / "claims.png"
    forest.forest_figure(out, [paired, unpaired])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _scene_runs(means: dict, seeds, n=60, spread=0.0, rng_seed=0):
    """Per-scene scores of crafted runs: (rft, turns) -> {seed: {scene: value}}; each seed of each
    model shifted by its own seed effect of SD ``spread`` (training variance)."""
    import random

    rng = random.Random(rng_seed)
    base = {f"t{i}": rng.random() * 0.2 for i in range(n)}
    out = {}
    for key, m in means.items():
        out[key] = {}
        for s in seeds:
            eff = rng.gauss(0, spread)
            out[key][s] = {k: m + v + eff for k, v in base.items()}
    return out


def _with_scenes(sms: dict, seeds, spread):
    runs = _scene_runs(sms, seeds, spread=spread)

    def scenes(recipe, metric):
        return runs.get((recipe.rft, recipe.turns))
    return _tables(sms, seeds=len(seeds)), scenes


def test_training_variance_makes_a_scene_only_verdict_inconclusive_and_halves_are_checked():
    sms = {("none", "multi"): 0.50, ("none", "single"): 0.49, ("gspo-ssr", "multi"): 0.515, ("gspo-ssr", "single"): 0.45}
    seeds = (0, 1, 2, 3, 4)
    tables, scenes = _with_scenes(sms, seeds, spread=0.0)
    alone = C.evaluate(CLAIMS["rft_helps"], tables, scenes=scenes)
    assert alone.verdict == C.AGREES                      # the scenes alone: a clear +0.015
    big = {"sms": stats_tv(0.05), "action": stats_tv(0.05)}
    widened = C.evaluate(CLAIMS["rft_helps"], tables, scenes=scenes, tv=big)
    o = widened.outcomes[0]
    assert widened.verdict == C.INCONCLUSIVE and o.paired["sms"].method == "bootstrap+seeds"
    assert o.halves is not None and o.stable is not None
    grid = C.claims_grid([widened], tv=big)
    row = grid.rows[0]
    assert row[grid.headers.index("seeds")] == "5" and "/" in row[grid.headers.index("seed halves")]
    assert "1 comparisons, so at 95% about 0.1 could be decided by chance" in grid.caption
    assert "training variance" in grid.caption and "s = 0.0500" in grid.caption


def stats_tv(sd):
    from socialnav_moe.report.stats import TrainingVariance

    return TrainingVariance(sd ** 2, 8, 2)


def test_a_decided_difference_below_the_papers_says_smaller():
    from socialnav_moe.report.stats import Paired

    p = Paired(0.01, 0.005, 0.015, 3, 500, "bootstrap")
    assert C.effect_size(p, C.AGREES, 0.028) == "smaller than the paper's"
    assert C.effect_size(p, C.AGREES, 0.01) == ""
    assert C.effect_size(p, C.AGREES, 0.001) == "larger than the paper's"
    assert C.effect_size(p, C.INCONCLUSIVE, 0.028) == ""


def test_seed_halves_that_decide_differently_are_unstable():
    o = C.Outcome(C.Comparison("t", {}, {}), None, None, C.AGREES, halves=(C.AGREES, C.INCONCLUSIVE))
    assert o.stable is False
    assert C.Outcome(C.Comparison("t", {}, {}), None, None, C.AGREES, halves=(C.AGREES, C.AGREES)).stable
    assert C.Outcome(C.Comparison("t", {}, {}), None, None, C.AGREES).stable is None
    res = C.ClaimResult("x", "text", None, "t", [o])
    assert C.stability([res]) == (1, 1)
