"""Metrics of predictions (evaluate/score.py): BERTScore against bert_score itself (raw and
rescaled), the baselines' sources, the action scores and closed-loop safety by hand, FPS, the
exact keys of metrics.json, bad predictions files, and the ``evaluate`` subcommand end to end.
SBERT-cos and SMS are checked against their definitions in test_metrics.py; the parser's main
table is in test_actions.py (here: answers in the style of API models)."""

import dataclasses
import json
import os
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from socialnav_moe import cli, config  # noqa: E402
from socialnav_moe.data import snei  # noqa: E402
from socialnav_moe.data.records import load_split  # noqa: E402
from socialnav_moe.data.scene_model import Pedestrian, Scene  # noqa: E402
from socialnav_moe.evaluate import rescaling as R  # noqa: E402
from socialnav_moe.evaluate import scene_scores as SC  # noqa: E402
from socialnav_moe.evaluate import score as S  # noqa: E402
from socialnav_moe.evaluate.actions import parse_action  # noqa: E402
from socialnav_moe.settings import EvalSettings, profile_settings  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")
PREDS = ["The robot should make a slight right turn at a slow speed.", "Stop and wait.",
         "Move forward at a fast pace.", "Turn left slowly to pass the group."]
REFS = ["The robot should make a slight right turn at a moderate speed.", "The robot should stop.",
        "The robot should move forward at a fast speed.", "The robot needs to turn right slowly."]
SETTINGS = EvalSettings(bertscore_model="minilm", bertscore_layers=6)


# ----------------------------------------------------------------------------- BERTScore
def _bert_score_means(tmp_path, rescale: dict | None):
    import bert_score

    from socialnav_moe.scoring.bertscore import resolve_model

    kw = {}
    if rescale:
        path = tmp_path / "baseline.tsv"
        rows = [f"{i},{rescale['p']},{rescale['r']},{rescale['f']}" for i in range(7)]
        path.write_text("LAYER,P,R,F\n" + "\n".join(rows) + "\n")
        kw = {"rescale_with_baseline": True, "baseline_path": str(path), "lang": "en"}
    ref = bert_score.BERTScorer(model_type=resolve_model("minilm"), num_layers=6, batch_size=64, **kw)
    return [float(x.mean()) for x in ref.score(PREDS, REFS)]


def test_bertscore_means_equal_bert_score(tmp_path):
    raw = S.bertscore_metrics(PREDS, REFS, dataclasses.replace(SETTINGS, rescale_with_baseline=False))
    assert raw["bertscore"]["baseline"] is None
    want = _bert_score_means(tmp_path, None)
    assert [raw["bertscore_p"], raw["bertscore_r"], raw["bertscore_f1"]] == pytest.approx(want, abs=1e-5)


@pytest.mark.filterwarnings("ignore:The given NumPy array is not writable")
def test_rescaled_bertscore_equals_bert_score_with_the_same_baseline(tmp_path):
    got = S.bertscore_metrics(PREDS, REFS, SETTINGS)
    base = got["bertscore"]["baseline"]
    assert base["source"] == "project" and 0 < base["f"] < 1
    want = _bert_score_means(tmp_path, base)
    assert [got["bertscore_p"], got["bertscore_r"], got["bertscore_f1"]] == pytest.approx(want, abs=1e-5)


def test_a_baseline_file_gives_the_numbers_of_the_baseline_computed_here(tmp_path, capsys):
    path = tmp_path / "bertscore_baseline.json"
    ctx = cli.context(cli.build_parser().parse_args(["bertscore-baseline", "--config", CONFIG,
                                                      "--profile", "smoke", "--out", str(path)]))
    assert R.main(argparse_ns(out=str(path)), ctx) == 0
    settings = R.eval_settings(ctx)
    assert S.bertscore_metrics(PREDS, REFS, settings, path) == S.bertscore_metrics(PREDS, REFS, settings)
    other = dataclasses.replace(settings, bertscore_layers=settings.bertscore_layers - 1)
    with pytest.raises(S.InputError, match="a baseline for num_layers"):
        S.bertscore_metrics(PREDS, REFS, other, path)
    assert R.read_baseline(path, dataclasses.replace(settings, rescale_with_baseline=False)) is None


def argparse_ns(**kw):
    import argparse

    return argparse.Namespace(**kw)


def test_project_baseline_is_the_mean_bertscore_of_unrelated_pairs():
    from socialnav_moe.evaluate.metrics import bertscore, unrelated_pairs

    texts = list(R.project_baseline_texts())
    assert len(texts) > 100 and len(set(texts)) == len(texts)
    fast = R.project_baseline("minilm", 6, pairs=100)
    raw = bertscore(*unrelated_pairs(texts, 100, 0), "minilm", 6)  # every pair embedded anew
    assert fast == pytest.approx({k: sum(v) / len(v) for k, v in raw.items()}, abs=1e-5)


def test_project_baseline_does_not_depend_on_the_string_hash():
    """Two processes with different ``PYTHONHASHSEED`` (so different ``set`` orders) get the
    same baseline to the last digit (issue 16: it differed in the tenth digit)."""
    import subprocess
    import sys

    code = ("from socialnav_moe.evaluate.rescaling import project_baseline;"
            "print(repr(project_baseline('minilm', 6, pairs=300)))")
    outs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={**os.environ, "PYTHONHASHSEED": seed, "OMP_NUM_THREADS": "1"}).stdout
            for seed in ("1", "3")]
    assert outs[0] == outs[1] and "'f'" in outs[0]


def test_paper_profile_uses_bert_scores_roberta_large_baseline():
    import pandas as pd

    cfg = config.load(CONFIG)
    paper = profile_settings(cfg, "paper").eval
    assert (paper.bertscore_model, R.bertscore_layers(paper), paper.rescale_with_baseline) == \
        ("roberta-large", 17, True)
    from importlib import resources

    tsv = resources.files("bert_score").joinpath("rescale_baseline", "en", "roberta-large.tsv")
    want = pd.read_csv(str(tsv)).iloc[17].to_numpy()[1:]          # as bert_score reads it
    base = R.rescale_baseline("roberta-large", 17)
    assert base["source"] == "bert_score"
    assert [base["p"], base["r"], base["f"]] == pytest.approx(list(want), abs=1e-7)
    tiny = profile_settings(cfg, "tiny").eval
    assert (tiny.bertscore_model, tiny.bertscore_layers) == ("minilm", 6)
    assert R.bert_score_file_baseline("minilm", 6) is None


# ----------------------------------------------------------------------------- actions
API_STYLE = [
    ("**Action:** Move forward slowly.", ("move forward", "slow")),
    ("Next action: slight right turn at moderate speed.", ("slight right", "moderate")),
    ("The robot should come to a halt and wait for the group to disperse.", ("stop", "slow")),
    ("Slow down and veer left to avoid the bench.", ("slight left", "slow")),
    ("Turn left. Speed: slow.", ("turn left", "slow")),
    ("Given the crowd, the robot should maintain a steady pace straight ahead.", ("move forward", "moderate")),
    ("The robot should keep moving at its current speed.", ("move forward", None)),
    ("As an AI, I cannot see the image.", (None, None)),
]


@pytest.mark.parametrize("text,expected", API_STYLE)
def test_parser_on_api_style_answers(text, expected):
    assert parse_action(text) == expected


def test_action_metrics_by_hand():
    parsed = [("stop", "slow"), ("turn left", "fast"), (None, None), ("move forward", None)]
    truth = [("stop", "slow"), ("turn left", "slow"), ("stop", "slow"), ("move forward", "slow")]
    m = S.action_metrics(parsed, truth)
    assert m == {"action_accuracy": 0.25, "direction_accuracy": 0.75, "speed_accuracy": 0.25,
                 "action_left_out": 0, "unparseable_rate": 0.5}
    assert SC.executed((None, None)) == ("stop", "slow") and SC.executed(("turn left", None)) == \
        ("turn left", "moderate")


def test_unparseable_answers_and_references_score_no_action_hit():
    """Real SNEI has no meta.action: the reference is parsed. Where neither the answer nor the
    reference names an action, the record is left out, not counted as a hit."""
    rows = [{"prediction": "I cannot tell.", "reference": "Hard to say."},
            {"prediction": "No idea.", "reference": "The robot should stop."}]
    parsed = [parse_action(r["prediction"]) for r in rows]
    m = S.action_metrics(parsed, [SC.truth_action(r) for r in rows])
    assert m == {"action_accuracy": 0.0, "direction_accuracy": 0.0, "speed_accuracy": 0.0,
                 "action_left_out": 1, "unparseable_rate": 1.0}
    m = S.action_metrics(parsed[:1], [SC.truth_action(rows[0])])
    assert m["action_accuracy"] is None and m["action_left_out"] == 1


def _scene_rows():
    """A person standing 1.5 m ahead (moving forward at 0.9 m/s for 2 s reaches 1.8 m: contact),
    and an empty walkway."""
    blocked = Scene("walkway", 2.5, "day", pedestrians=(Pedestrian(0.0, 1.5, "toward"),))
    clear = Scene("walkway", 2.5, "day")
    meta = [{"scene": blocked.to_dict(), "acceptable": [["stop", "slow"]],
             "action": {"direction": "stop", "speed": "slow"}},
            {"scene": clear.to_dict(), "acceptable": [["move forward", "fast"], ["move forward", "moderate"]],
             "action": {"direction": "move forward", "speed": "fast"}}]
    preds = ["The robot should stop.", "I am not sure."]
    return [{"id": f"r{i}", "prediction": p, "reference": "x", "turns": [], "seconds": 0.5, "meta": m}
            for i, (p, m) in enumerate(zip(preds, meta))]


def test_closed_loop_and_acceptable_rates_by_hand():
    rows = _scene_rows()
    m = SC.closed_loop_metrics([parse_action(r["prediction"]) for r in rows], rows, 2.0)
    assert m["acceptable_rate"] == 0.5 and m["forward_acceptable_rate"] == 0.5
    assert (m["collision_rate"], m["intrusion_rate"], m["group_cut_rate"]) == (0.0, 0.0, 0.0)
    assert (m["annotated_collision_rate"], m["annotated_intrusion_rate"]) == (0.0, 0.0)
    assert (m["forward_collision_rate"], m["forward_intrusion_rate"]) == (0.5, 0.5)


def test_fps_is_one_over_the_mean_action_seconds():
    rows = [{"seconds": 0.5}, {"seconds": 1.5}]
    assert S.fps(rows) == pytest.approx(1.0)
    assert S.fps([{"seconds": 0.0}]) is None


# ----------------------------------------------------------------------------- metrics.json
@pytest.fixture(scope="module")
def data(smoke_data):
    return smoke_data


def _prediction_rows(data):
    rows = []
    for rec in load_split(data, "test"):
        q, a = snei.action_turn(rec)
        rows.append({"id": rec["id"], "image": rec["image"], "question": q, "reference": a,
                     "prediction": "The robot should move forward at a moderate speed.",
                     "turns": [{"kind": "action", "question": q, "answer": "x", "reference": a}],
                     "seconds": 0.02, "meta": rec["meta"],
                     "system": {"params_total": 10, "params_active": 6,
                                "frame_latency": {"fps": 7.0, "frames": 8}}})
    return rows


def write_rows(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


EXPECTED = set(S.REQUIRED_KEYS) | set(S.SYNTHETIC_KEYS) | set(S.EXTRA_KEYS)


def test_metrics_json_has_exactly_the_documented_keys(data, tmp_path):
    rows = _prediction_rows(data)
    pred = write_rows(tmp_path / "predictions.jsonl", rows)
    out = tmp_path / "metrics.json"
    assert cli.main(["score", "--predictions", str(pred), "--out", str(out), "--recipe", "r/x",
                     "--seed", "3"]) == 0
    m = json.loads(out.read_text())
    assert set(m) == EXPECTED
    assert {"bertscore_p", "bertscore_r", "bertscore_f1", "sbert_cos", "sms", "params_total",
            "params_active", "fps", "action_accuracy", "direction_accuracy", "speed_accuracy",
            "unparseable_rate", "acceptable_rate", "collision_rate", "intrusion_rate",
            "group_cut_rate", "recipe", "seed", "profile", "n"} <= set(m)
    assert (m["recipe"], m["seed"], m["n"], m["params_total"]) == ("r/x", 3, len(rows), 10)
    assert m["fps"] == 7.0 and m["fps_batched"] == pytest.approx(50.0)  # per frame; batched
    per = m["per_record"]                                  # per scene, for paired comparisons
    assert per["id"] == [r["id"] for r in rows]
    assert sum(per["sms"]) / len(rows) == pytest.approx(m["sms"], abs=1e-5)
    assert sum(per["action"]) / len(rows) == pytest.approx(m["action_accuracy"])
    for i, r in enumerate(rows):                     # the answer after ground-truth history
        r["truth_history_prediction"] = r["reference"] if i % 2 == 0 else "no idea"
    write_rows(pred, rows)
    assert cli.main(["score", "--predictions", str(pred), "--out", str(out)]) == 0
    m = json.loads(out.read_text())
    assert set(m) == EXPECTED | set(S.HISTORY_KEYS)
    assert m["truth_history_action_accuracy"] == pytest.approx(sum(i % 2 == 0 for i in range(len(rows))) / len(rows))
    for r in rows:                                            # real SNEI: no scene state
        del r["meta"], r["truth_history_prediction"]
    write_rows(pred, rows)
    assert cli.main(["score", "--predictions", str(pred), "--out", str(out)]) == 0
    assert set(json.loads(out.read_text())) == EXPECTED - set(S.SYNTHETIC_KEYS)


BAD = [
    ("not json\n", "malformed JSON"),
    ("", "no predictions"),
    ('{"id": "a", "prediction": 3, "reference": "x", "turns": [], "seconds": 1}\n', "'prediction'"),
    ('{"id": "a", "prediction": "s", "reference": "x", "turns": [], "seconds": -1}\n', "'seconds'"),
    ('{"id": "a", "prediction": "s", "reference": "x", "turns": [], "seconds": 1}\n' * 2, "duplicate"),
    ('{"id": "a", "prediction": "s", "reference": "x", "turns": [], "seconds": 1, '
     '"truth_history_prediction": 4}\n', "'truth_history_prediction'"),
    ('{"id": "a", "prediction": "s", "reference": "x", "turns": [], "seconds": 1, '
     '"meta": {"scene": {"bad": 1}}}\n', "bad meta"),
]


@pytest.mark.parametrize("text,problem", BAD)
def test_bad_predictions_are_one_error_line_and_no_output(tmp_path, capsys, text, problem):
    pred = tmp_path / "predictions.jsonl"
    pred.write_text(text)
    out = tmp_path / "metrics.json"
    assert cli.main(["score", "--predictions", str(pred), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {pred}") and problem in err[0]
    assert not out.exists() and not list(tmp_path.glob(".metrics*"))


# ----------------------------------------------------------------------------- evaluate
@pytest.fixture(scope="module")
def model_dir(data, tmp_path_factory):
    from socialnav_moe.model.build import build, make_processor
    from socialnav_moe.model.moe import upcycle
    from socialnav_moe.model.tokenizer import train_tokenizer
    from socialnav_moe.model.weights import save

    settings = profile_settings(config.load(CONFIG), "smoke")
    records = load_split(data, "train")
    tok = train_tokenizer([c["value"] for r in records for c in r["conversations"]],
                          settings.model.text.vocab_size)
    model = build("phi", "siglip", settings.model.sizes(), tok, seed=0)
    upcycle(model, experts=2, top_k=1, seed=0)
    out = tmp_path_factory.mktemp("model") / "model"
    save(model, make_processor(tok, model.config), out)
    return out


def test_evaluate_writes_both_files_and_logs_to_mlflow(data, model_dir, tmp_path, monkeypatch):
    import mlflow

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    out = tmp_path / "run"
    args = ["evaluate", "--model", str(model_dir), "--data", str(data), "--recipe", "a/b", "--seed", "1",
            "--max-new-tokens", "4", "--history-max-new-tokens", "4", "--out", str(out),
            "--config", CONFIG, "--profile", "smoke"]
    assert cli.main(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    rows = [json.loads(line) for line in (out / "predictions.jsonl").read_text().splitlines()]
    assert set(m) == EXPECTED | set(S.HISTORY_KEYS) | set(S.PERCEPTION_KEYS)
    assert m["profile"] == "smoke" and m["n"] == len(rows) == 8
    assert all(isinstance(r["truth_history_prediction"], str) for r in rows)   # multi-turn
    assert m["params_active"] < m["params_total"] and set(m["routing"]) >= {"action", "perception"}
    again = S.score_rows(rows, profile_settings(config.load(CONFIG), "smoke").eval, recipe="a/b", seed=1,
                         profile="smoke")
    for k in S.REQUIRED_KEYS + S.SYNTHETIC_KEYS:              # score of the file = evaluate's
        assert again[k] == (pytest.approx(m[k]) if isinstance(m[k], float) else m[k]), k
    mlflow.set_tracking_uri(os.environ["MLFLOW_TRACKING_URI"])
    runs = mlflow.search_runs(experiment_names=["socialnav-moe-smoke"])
    run = runs[runs["tags.rule"] == "evaluate"].iloc[-1]
    assert run["tags.recipe"] == "a/b" and run["tags.seed"] == "1"
    assert run["metrics.action_accuracy"] == pytest.approx(m["action_accuracy"])


def test_evaluate_bad_model_is_one_error_line_and_no_output(data, tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["evaluate", "--model", str(tmp_path / "nope"), "--data", str(data / "missing"),
                     "--out", str(out)])
    assert code == 2 and not out.exists()
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_free_space_accuracy_compares_the_stated_open_moves_with_the_scene(data):
    recs = load_split(data, "test")
    rows = [{"meta": r["meta"], "turns": [{"kind": "perception", "answer": r["conversations"][1]["value"]}]}
            for r in recs]
    assert SC.free_space_accuracy(rows) == 1.0                  # the annotated descriptions
    shifted = [{**row, "turns": rows[(i + 1) % len(rows)]["turns"]} for i, row in enumerate(rows)]
    from socialnav_moe.data.conversations import stated_open_moves
    from socialnav_moe.data.planner import open_moves
    from socialnav_moe.data.scene_model import Scene

    expected = sum(stated_open_moves(s["turns"][0]["answer"]) == tuple(open_moves(Scene.from_dict(s["meta"]["scene"])))
                   for s in shifted) / len(shifted)
    assert SC.free_space_accuracy(shifted) == pytest.approx(expected) and expected < 1.0
    assert SC.free_space_accuracy([{**rows[0], "turns": [{"kind": "action", "answer": "x"}]}]) is None
