"""Where asqrl keeps what it builds once and reuses (reference distributions, tuned β).

The folder is ``$ASQ_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/asqrl``, else
``~/.cache/asqrl``. Everything in it can be deleted at any time; it is rebuilt.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache folder (not created until something is written)."""
    if os.environ.get("ASQ_CACHE_DIR"):
        return Path(os.environ["ASQ_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "asqrl"


def cache_path(kind: str, key: str, suffix: str = ".json") -> Path:
    """Path of one cached artefact, e.g. ``cache_path("references", "grid-ab12")``."""
    return cache_dir() / kind / f"{key}{suffix}"
