"""A SQLite cache of language-model answers, so that a rerun asks nothing.

Keyed by endpoint, model, the exact prompt, the sample number and the request
options. Every answer is written in its own transaction (and the database runs
in WAL mode), so a process killed mid-run leaves a valid file holding every
answer committed before it died. Only well-formed answers are stored.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import time
from pathlib import Path

from ..cache import cache_dir

SCHEMA = """
CREATE TABLE IF NOT EXISTS answers (
    key TEXT PRIMARY KEY,
    endpoint TEXT NOT NULL,
    model TEXT NOT NULL,
    prompt TEXT NOT NULL,
    sample INTEGER NOT NULL,
    content TEXT NOT NULL,
    created REAL NOT NULL
)
"""


def default_cache_path() -> Path:
    return cache_dir() / "llm.sqlite"


def answer_key(endpoint: str, model: str, prompt: str, sample: int, options: dict) -> str:
    blob = json.dumps([endpoint, model, prompt, sample, options], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


class ResponseCache:
    """Answers by key; open with a path (default: ``$ASQ_CACHE_DIR/llm.sqlite``)."""

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        self.path = Path(path) if path is not None else default_cache_path()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, timeout=30)
        self._db.execute("PRAGMA journal_mode=WAL")
        with self._db:
            self._db.execute(SCHEMA)

    def get(self, key: str) -> str | None:
        row = self._db.execute("SELECT content FROM answers WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def put(self, key: str, endpoint: str, model: str, prompt: str, sample: int, content: str) -> None:
        with self._db:
            self._db.execute("INSERT OR REPLACE INTO answers VALUES (?, ?, ?, ?, ?, ?, ?)",
                             (key, endpoint, model, prompt, sample, content, time.time()))

    def __len__(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM answers").fetchone()[0])

    def close(self) -> None:
        self._db.close()
