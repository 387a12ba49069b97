"""`act` and `Navigator`: a trained model a robot can call (issue 15, item 5)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from socialnav_moe import cli
from socialnav_moe.evaluate import navigator as N

SIZES = dict(hidden=32, layers=2, heads=4, intermediate=64, image_size=32, patch=8,
             vision_hidden=32, vision_layers=1, vision_heads=4, vision_intermediate=64,
             max_positions=512)
CHAIN = "results/smoke/phi-siglip/frozen-multi-augmented/seed0/sft/gspo-ssr/moe-e4k1"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    """An untrained tiny VLM folder (its answers are noise, its protocol is the real one)."""
    from socialnav_moe.model.build import build, make_processor
    from socialnav_moe.model.tokenizer import train_tokenizer
    from socialnav_moe.model.weights import save

    tok = train_tokenizer(["The robot should make a slight right at a moderate speed.",
                           "What do you see? A person directly ahead, about 3 meters away."] * 10, 320)
    model = build("phi", "siglip", SIZES, tok, seed=0)
    path = tmp_path_factory.mktemp("nav") / "model"
    save(model, make_processor(tok, model.config), path)
    return path


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("frame") / "frame.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(path)
    return path


def test_act_runs_the_dialogue_and_parses_the_answer(model_dir, frame):
    nav = N.Navigator.from_pretrained(model_dir, max_new_tokens=8, history_max_new_tokens=8)
    d = nav.act(frame)
    assert [t["question"] for t in d.turns] == [*N.EARLIER_QUESTIONS, N.ACTION_QUESTION]
    assert d.answer == d.turns[-1]["answer"]
    from socialnav_moe.evaluate.actions import parse_action
    assert (d.direction, d.speed) == parse_action(d.answer)
    assert 0 < d.seconds <= d.dialogue_seconds
    # the same frame as a PIL image or an array gives the same decision (greedy, one reader)
    again = nav.act(np.asarray(Image.open(frame).convert("RGB")))
    assert again.turns == d.turns
    # a given history replaces the model's own earlier answers: only the action question is asked
    history = [{"question": "What do you see?", "answer": "Nobody is around."}]
    h = nav.act(frame, history=history)
    assert h.turns[:-1] == history and h.turns[-1]["question"] == N.ACTION_QUESTION


def test_cli_prints_the_same_decision_as_the_api(model_dir, frame, tmp_path, capsys):
    hist = tmp_path / "history.json"
    hist.write_text(json.dumps([{"question": "What do you see?", "answer": "A wall."}]))
    assert cli.main(["act", "--model", str(model_dir), "--image", str(frame), "--history",
                     str(hist), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    api = N.Navigator.from_pretrained(model_dir).act(frame, history=N.read_history(hist))
    assert printed["answer"] == api.answer and printed["turns"] == api.turns
    assert cli.main(["act", "--model", str(model_dir), "--image", str(frame)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == ["answer", "direction", "speed", "latency"]


@pytest.mark.parametrize("bad", ["history", "image", "model"])
def test_bad_input_is_one_error_line(model_dir, frame, tmp_path, capsys, bad):
    args = {"model": str(model_dir), "image": str(frame), "history": None}
    if bad == "history":
        args["history"] = str(tmp_path / "h.json")
        Path(args["history"]).write_text('[{"question": "What do you see?"}]')
    elif bad == "image":
        args["image"] = str(tmp_path / "x.png")
        Path(args["image"]).write_bytes(b"not an image")
    else:
        args["model"] = str(tmp_path)
    argv = ["act", "--model", args["model"], "--image", args["image"]]
    argv += ["--history", args["history"]] if args["history"] else []
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err


@pytest.mark.slow
def test_the_smoke_model_answers_as_its_evaluation_did(smoke_table1):
    """On the trained smoke model, act() with a test record's questions gives the answers that
    the evaluation wrote for that record (own history, greedy)."""
    tree, _ = smoke_table1
    row = json.loads((tree / CHAIN / "predictions.jsonl").read_text().splitlines()[0])
    nav = N.Navigator.from_pretrained(tree / CHAIN / "model")
    questions = [t["question"] for t in row["turns"]]
    action = [t["kind"] for t in row["turns"]].index("action")
    d = nav.act(tree / "results/smoke/data/augmented/images" / row["image"],
                question=questions[action], earlier_questions=tuple(questions[:action]))
    assert [t["answer"] for t in d.turns] == [t["answer"] for t in row["turns"][:action + 1]]
    assert d.answer == row["prediction"]


def test_http_endpoint_answers_as_the_api_and_refuses_bad_requests(model_dir, frame):
    """``serve``: POST /act gives the decision ``Navigator.act`` gives; a bad request is one 400
    line and the server goes on; /health says which model."""
    import base64
    import threading
    import urllib.error
    import urllib.request

    from socialnav_moe.evaluate import serve

    server = serve.make_server(str(model_dir), port=0)
    server.RequestHandlerClass.log_message = lambda *a: None
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{server.server_address[1]}"

    def post(payload, raw=None):
        req = urllib.request.Request(f"{url}/act", data=raw or json.dumps(payload).encode(),
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())

    try:
        image = base64.b64encode(frame.read_bytes()).decode()
        history = [{"question": N.EARLIER_QUESTIONS[0], "answer": "A person ahead."}]
        code, got = post({"image": image, "history": history})
        want = N.Navigator.from_pretrained(model_dir).act(frame, history=history)
        assert code == 200 and got["answer"] == want.answer
        assert (got["direction"], got["speed"]) == (want.direction, want.speed)
        assert [t["question"] for t in got["turns"]] == [N.EARLIER_QUESTIONS[0], N.ACTION_QUESTION]
        for bad, problem in [({"image": "not base64!"}, "image: not base64"),
                             ({"image": base64.b64encode(b"GIF89a junk").decode()}, "image: "),
                             ({"image": image, "history": [{"question": 1}]}, "history:turn 1"),
                             ({"picture": image}, "expected {")]:
            code, reply = post(bad)
            assert code == 400 and problem in reply["error"], reply
        code, reply = post(None, raw=b"\xff\xfe not json")
        assert code == 400 and "not JSON" in reply["error"]
        with urllib.request.urlopen(f"{url}/health", timeout=10) as r:
            assert json.loads(r.read()) == {"status": "ok", "model": str(model_dir)}
        assert post({"image": image})[0] == 200          # still serving after the bad ones
    finally:
        server.shutdown()
        server.server_close()
