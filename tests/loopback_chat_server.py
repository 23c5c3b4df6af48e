"""A real OpenAI-compatible chat-completions HTTP server on loopback, for testing the VLM scheduler client.

Its behaviour is set per test: ``answer`` (the content to return), ``script`` (contents to return in order, one per
request, before falling back to ``answer``), ``delay`` (seconds before answering), ``status`` (an HTTP error code
instead of an answer), ``raw`` (a non-JSON body), ``refusal`` (an OpenAI-style refusal).
Every request is recorded with its headers and JSON body.
"""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class ChatServer:
    def __init__(self) -> None:
        self.answer: str = "1"
        self.script: list[str] = []
        self.delay: float = 0.0
        self.status: int | None = None
        self.raw: bytes | None = None
        self.refusal: bool = False
        self.requests: list[dict] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:  # keep test output clean
                pass

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(length))
                server.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
                if server.delay:
                    time.sleep(server.delay)
                if server.status is not None:
                    self.send_response(server.status)
                    self.end_headers()
                    self.wfile.write(b'{"error": "boom"}')
                    return
                if server.raw is not None:
                    payload = server.raw
                else:
                    answer = server.script.pop(0) if server.script else server.answer
                    message = {"role": "assistant", "content": None if server.refusal else answer}
                    if server.refusal:
                        message["refusal"] = "I can't help with that."
                    payload = json.dumps(
                        {
                            "id": "x",
                            "object": "chat.completion",
                            "choices": [{"index": 0, "message": message, "finish_reason": "stop"}],
                        }
                    ).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def __enter__(self) -> ChatServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
