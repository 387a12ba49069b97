"""API baselines (evaluate/baselines.py) against a small OpenAI-compatible server started here
on 127.0.0.1 (http.server in a thread, canned answers): the multi-turn protocol, the inline
base64 image, the key (sent as a bearer token, never written), the predictions format that
``score`` reads, and one-line errors."""

import base64
import io
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from socialnav_moe import cli, config
from socialnav_moe.data import snei
from socialnav_moe.data.records import load_image, load_split, strip_image_token  # noqa: E402
from socialnav_moe.evaluate import baselines as B
from socialnav_moe.settings import profile_settings

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")
KEY = "sk-test-0123456789-secret"
ACTION_ANSWER = "The robot should stop and wait."


class Server:
    """Canned chat completions: the action answer for the action question, else a description.
    ``status`` != 200 answers every request with that error."""

    def __init__(self, action_questions: set[str], max_requests: int = 500):
        self.requests: list[dict] = []
        self.status = 200
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's name
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append({"path": self.path, "auth": self.headers.get("Authorization"),
                                       "body": body})
                if outer.status != 200 or len(outer.requests) > max_requests:
                    return self._send(outer.status if outer.status != 200 else 429,
                                      {"error": {"message": "bad request", "type": "invalid_request_error"}})
                last = body["messages"][-1]["content"]
                text = last if isinstance(last, str) else last[0]["text"]
                answer = ACTION_ANSWER if text in action_questions else "I see a person ahead."
                self._send(200, {"id": "c1", "object": "chat.completion", "created": 0,
                                 "model": body["model"], "choices": [{
                                     "index": 0, "finish_reason": "stop",
                                     "message": {"role": "assistant", "content": answer}}],
                                 "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}})

            def _send(self, status, obj):
                data = json.dumps(obj).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.timeout = 5
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05},
                                       daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


@pytest.fixture(scope="module")
def data(smoke_data):
    return smoke_data


@pytest.fixture()
def server(data):
    questions = {strip_image_token(snei.action_turn(r)[0]) for r in load_split(data, "test")}
    with Server(questions) as s:
        yield s


def run_cli(server, data, out, *extra):
    return cli.main(["baseline", "--name", "fake", "--data", str(data), "--out", str(out),
                     "--base-url", server.url, "--api-model", "fake-vlm",
                     "--api-key-env", "SNM_TEST_KEY", *map(str, extra)])


def test_multi_turn_protocol_image_and_key(server, data, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SNM_TEST_KEY", KEY)
    out = tmp_path / "predictions.jsonl"
    assert run_cli(server, data, out, "--limit", 2) == 0
    records = load_split(data, "test")[:2]
    n_turns = [len(snei.pairs(r)) for r in records]
    assert len(server.requests) == sum(n_turns)
    assert all(r["path"] == "/v1/chat/completions" and r["auth"] == f"Bearer {KEY}" for r in server.requests)
    first = server.requests[0]["body"]
    assert first["model"] == "fake-vlm" and first["temperature"] == 0
    (msg,) = first["messages"]
    url = msg["content"][1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    from PIL import Image

    img = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert img.size == load_image(data / "images", records[0]["image"]).size
    second = server.requests[1]["body"]["messages"]          # the API model's own earlier answer
    assert [m["role"] for m in second] == ["user", "assistant", "user"]
    assert second[1]["content"] == "I see a person ahead." and isinstance(second[2]["content"], str)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["id"] for r in rows] == [r["id"] for r in records]
    for row, rec in zip(rows, records):
        assert row["prediction"] == ACTION_ANSWER and len(row["turns"]) == len(snei.pairs(rec))
        assert row["reference"] == snei.action_turn(rec)[1] and row["seconds"] >= 0
        assert row["system"]["params_total"] is None and row["system"]["hardware"]["device"] == "api"
    captured = capsys.readouterr()
    assert KEY not in out.read_text() and KEY not in captured.out + captured.err
    metrics = tmp_path / "metrics.json"                        # score reads the same format
    assert cli.main(["score", "--predictions", str(out), "--out", str(metrics)]) == 0
    m = json.loads(metrics.read_text())
    assert m["n"] == 2 and m["params_total"] is None and m["unparseable_rate"] == 0.0
    assert KEY not in metrics.read_text()


def test_single_turn_sends_the_action_question_alone(server, data, tmp_path, monkeypatch):
    monkeypatch.setenv("SNM_TEST_KEY", KEY)
    out = tmp_path / "p.jsonl"
    assert run_cli(server, data, out, "--turns", "single", "--limit", 3) == 0
    assert len(server.requests) == 3
    assert all(len(r["body"]["messages"]) == 1 for r in server.requests)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert all([t["kind"] for t in r["turns"]] == ["action"] for r in rows)


def test_missing_key_is_one_error_line_and_no_output(server, data, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("SNM_TEST_KEY", raising=False)
    out = tmp_path / "p.jsonl"
    assert run_cli(server, data, out) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "SNM_TEST_KEY" in err[0] and not out.exists() and not server.requests


def test_api_error_is_one_error_line_without_the_key(server, data, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SNM_TEST_KEY", KEY)
    server.status = 400                                       # not retried by the client
    out = tmp_path / "p.jsonl"
    assert run_cli(server, data, out, "--limit", 2) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {server.url}") and "API request failed" in err[0]
    assert KEY not in err[0] and not out.exists() and len(server.requests) == 1


def test_baselines_come_from_the_config():
    known = profile_settings(config.load(CONFIG), "smoke").baselines
    s = B.baseline_settings(known, "gpt-4o")
    assert (s.model, s.api_key_env, s.params_total) == ("gpt-4o", "OPENAI_API_KEY", 2.0e11)
    assert B.baseline_settings(known, "gpt-4o", model="gpt-4o-mini").model == "gpt-4o-mini"
    from socialnav_moe.errors import InputError

    with pytest.raises(InputError, match="no baseline named"):
        B.baseline_settings(known, "nope")


def test_the_key_reaches_no_mlflow_run_log_or_artifact(server, data, tmp_path, monkeypatch, capsys):
    """The scored baseline, logged to a fresh MLflow store: no byte of the store, of its
    artifacts or of any file the two stages wrote holds the key (issue 16, item 5)."""
    monkeypatch.setenv("SNM_TEST_KEY", KEY)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}")
    (tmp_path / "store").mkdir()
    out = tmp_path / "run" / "predictions.jsonl"
    out.parent.mkdir()
    assert run_cli(server, data, out, "--limit", 2) == 0
    assert cli.main(["score", "--predictions", str(out), "--out", str(out.parent / "metrics.json"),
                     "--config", CONFIG, "--profile", "smoke"]) == 0
    captured = capsys.readouterr()
    assert KEY not in captured.out + captured.err
    written = [p for folder in (tmp_path / "store", tmp_path / "run") for p in folder.rglob("*")
               if p.is_file()]
    assert any(p.name == "mlflow.db" for p in written) and len(written) >= 3
    for p in written:
        assert KEY.encode() not in p.read_bytes(), p
