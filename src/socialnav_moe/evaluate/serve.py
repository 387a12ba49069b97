"""``python -m socialnav_moe serve --model DIR [--host 127.0.0.1] [--port 8000]``: a trained model
behind HTTP, for a robot on the same machine or network (standard library only).

* ``POST /act`` with a JSON body ``{"image": "<base64 PNG or JPEG>", "history": [{"question",
  "answer"}, ...] (optional), "question": "..." (optional)}`` answers ``200`` with the
  :class:`~socialnav_moe.evaluate.navigator.Decision` as JSON (``answer``, ``direction``,
  ``speed``, ``seconds``, ``dialogue_seconds``, ``turns``), the same as ``act --json``.
* A bad request gets ``400`` with ``{"error": "..."}`` (one line: what is wrong), a body over
  :data:`MAX_BODY` bytes ``413``, an unknown path ``404``; the server keeps running.
* ``GET /health``: ``{"status": "ok", "model": DIR}``.

Requests are answered one at a time (the model is not shared between threads). The server binds
127.0.0.1 unless ``--host`` says otherwise; it has no authentication, so expose it only on a
network you trust.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import sys
from dataclasses import asdict
from http.server import BaseHTTPRequestHandler, HTTPServer

from socialnav_moe.errors import InputError
from socialnav_moe.evaluate.navigator import ACTION_QUESTION, Navigator, check_history

MAX_BODY = 32 * 1024 * 1024


def decode_request(body: bytes) -> tuple[object, list[dict] | None, str]:
    """``(image, history, question)`` of a ``/act`` body; raises ``ValueError`` naming the problem."""
    from socialnav_moe import imaging

    try:
        req = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"the body is not JSON: {exc}") from None
    if not isinstance(req, dict) or not isinstance(req.get("image"), str):
        raise ValueError('expected {"image": "<base64 PNG or JPEG>", ...}')
    try:
        raw = base64.b64decode(req["image"], validate=True)
    except (binascii.Error, ValueError):
        raise ValueError("image: not base64") from None
    try:
        image = imaging.open_rgb(io.BytesIO(raw))
    except InputError as exc:
        raise ValueError(f"image: {exc.problem}") from None
    except Exception as exc:  # noqa: BLE001 - Pillow raises many types for bad files
        raise ValueError(f"image: cannot be read ({type(exc).__name__})") from None
    history = req.get("history")
    if history is not None:
        try:
            check_history(history, "history")
        except InputError as exc:
            raise ValueError(str(exc)) from None
    question = req.get("question") or ACTION_QUESTION
    if not isinstance(question, str):
        raise ValueError("question: expected a string")
    return image, history, question


def handler_class(nav: Navigator, model: str):
    """The request handler of one loaded :class:`Navigator`."""

    class Handler(BaseHTTPRequestHandler):
        def _reply(self, code: int, payload: dict) -> None:
            data = json.dumps(payload).encode("utf-8")
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self):  # noqa: N802 - http.server's name
            if self.path == "/health":
                self._reply(200, {"status": "ok", "model": model})
            else:
                self._reply(404, {"error": f"no such path {self.path}"})

        def do_POST(self):  # noqa: N802 - http.server's name
            if self.path != "/act":
                self._reply(404, {"error": f"no such path {self.path}"})
                return
            length = int(self.headers.get("Content-Length") or 0)
            if length > MAX_BODY:
                self._reply(413, {"error": f"body of {length} bytes; at most {MAX_BODY}"})
                return
            try:
                image, history, question = decode_request(self.rfile.read(length))
            except ValueError as exc:
                self._reply(400, {"error": str(exc)})
                return
            self._reply(200, asdict(nav.act(image, history=history, question=question)))

        def log_message(self, fmt, *args):
            print(f"serve: {self.address_string()} {fmt % args}", file=sys.stderr, flush=True)

    return Handler


def make_server(model: str, host: str = "127.0.0.1", port: int = 8000) -> HTTPServer:
    """The HTTP server of the model folder ``model`` (``port=0``: any free port)."""
    return HTTPServer((host, port), handler_class(Navigator.from_pretrained(model), str(model)))


def main(args, ctx) -> int:
    """``serve --model DIR [--host H] [--port P]``: serve until interrupted."""
    from socialnav_moe.model.weights import CheckpointError

    try:
        server = make_server(args.model, args.host, args.port)
    except CheckpointError as exc:
        raise InputError(args.model, str(exc).removeprefix(f"{args.model}: ")) from None
    host, port = server.server_address[:2]
    print(f"serve: {args.model} on http://{host}:{port}/act", file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
