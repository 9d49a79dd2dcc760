"""Finished episodes on disk, so that an interrupted sweep resumes where it stopped.

Each episode's result rows are written atomically as one JSON file as soon as the
episode ends, in a folder named by the content key of everything that determines
the results (:func:`asqrl.experiments.runner.sweep_store`); a rerun of the same sweep reads the
finished ones back and only runs the rest. A sweep with other settings uses
another folder, so nothing saved before is overwritten or mixed in.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from ..files import atomic_write


class EpisodeStore:
    """Result rows of finished episodes under ``folder/key/``."""

    def __init__(self, folder: str | os.PathLike[str], key: str) -> None:
        self.folder = Path(folder) / key

    def _path(self, name: str) -> Path:
        return self.folder / (re.sub(r"[^A-Za-z0-9_.+-]", "_", name) + ".json")

    def load(self, name: str) -> list[dict] | None:
        """The rows of a finished episode, or ``None`` (also for an unreadable record)."""
        try:
            return json.loads(self._path(name).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def save(self, name: str, rows: list[dict]) -> None:
        atomic_write(self._path(name), lambda f: json.dump(rows, f))
