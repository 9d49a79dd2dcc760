"""A local chat-completions server with deterministic rules, for the language-model tests."""

import json
import re
import threading
import time
from collections import defaultdict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

RELEVANT = {"laptop", "table", "human", "coffee", "goal", "obstacle"}


class FakeLLM:
    """Answers 1 for the four task features and 0 otherwise, unless a script says otherwise.

    ``script[feature]`` is a list of behaviours used one per request, then the
    rule: "good", "malformed", "schema", "bool", 500, "sleep" (answers after
    ``delay`` seconds) or "empty".
    """

    def __init__(self):
        self.script = defaultdict(list)
        self.requests = defaultdict(int)
        self.bodies = []
        self.delay = 2.0
        self.lock = threading.Lock()

    def total(self):
        return sum(self.requests.values())


def make_handler(fake):
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def _send(self, code, payload):
            body = json.dumps(payload).encode()
            try:
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the client gave up (time-out test)

        def do_POST(self):
            if not self.path.endswith("/chat/completions"):
                self._send(404, {"error": {"message": "not found"}})
                return
            request = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            prompt = request["messages"][-1]["content"]
            feature = re.search(r"^feature = (\w+) \(", prompt, re.M).group(1)
            with fake.lock:
                fake.requests[feature] += 1
                fake.bodies.append(request)
                behaviour = fake.script[feature].pop(0) if fake.script[feature] else "good"
            if behaviour == 500:
                self._send(500, {"error": {"message": "overloaded", "type": "server_error"}})
                return
            if behaviour == "sleep":
                time.sleep(fake.delay)
                behaviour = "good"
            content = {
                "good": json.dumps({"label": int(feature in RELEVANT)}),
                "malformed": f"I think {feature} matters: label 1",
                "schema": json.dumps({"relevant": "yes"}),
                "bool": json.dumps({"label": True}),
                "empty": "",
            }[behaviour]
            self._send(200, {
                "id": "chatcmpl-test", "object": "chat.completion", "created": 0, "model": request["model"],
                "choices": [{"index": 0, "finish_reason": "stop",
                             "message": {"role": "assistant", "content": content}}],
                "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
            })

    return Handler


@pytest.fixture
def llm_server():
    fake = FakeLLM()
    server = ThreadingHTTPServer(("127.0.0.1", 0), make_handler(fake))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    fake.url = f"http://127.0.0.1:{server.server_address[1]}/v1"
    yield fake
    server.shutdown()
    server.server_close()
