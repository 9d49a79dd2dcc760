"""A real arm's bags, dropped into a folder, become the participants' demonstrations.

The study file names a folder (``[demonstrations] folder``, relative to the study
file). A recording dropped into ``<folder>/participant-N/`` (a bag folder, or a
``.mcap``/``.db3`` file) is read by the same code as ``asq demos import`` and
recorded as participant N's current demonstration; it is then moved to
``participant-N/imported/``, or to ``participant-N/rejected/`` with a ``.txt`` that
says why. Only names the lab's recorder wrote are read: nothing here comes from a
request.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from pathlib import Path

from ..errors import AsqError
from .session import Conflict

log = logging.getLogger("asqrl.study")
SETTLE_S = 1.0  # a recording must be unchanged this long before it is read (the recorder may still be writing)


def _ready(path: Path) -> bool:
    files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        return False  # rosbag2 writes metadata.yaml when the bag is closed
    newest = max((p.stat().st_mtime for p in files), default=time.time())
    return time.time() - newest >= SETTLE_S


class BagWatcher:
    """Poll ``folder`` every ``interval`` seconds (a thread) and import what has settled."""

    def __init__(self, study, folder: Path, interval: float = 1.0) -> None:
        self.study, self.folder, self.interval = study, Path(folder), interval
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._thread = threading.Thread(target=self._run, name="asq-bag-watcher", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            try:
                self.poll()
            except Exception:  # never let one bad recording stop the watcher
                log.exception("bag watcher")

    def poll(self) -> list[tuple[int, str, str]]:
        """Import every settled recording once; returns (participant, name, outcome) for each."""
        done = []
        orders = {p["participant"]: tuple(p["conditions"]) for p in self.study.store.participants()}
        for number, order in orders.items():
            inbox = self.folder / f"participant-{number}"
            if not inbox.is_dir():
                continue
            for entry in sorted(inbox.iterdir(), key=lambda p: (p.stat().st_mtime, p.name)):
                if entry.name in ("imported", "rejected") or entry.name.startswith("."):
                    continue
                if not (entry.is_dir() or entry.suffix in (".mcap", ".db3")) or not _ready(entry):
                    continue
                step, _, _ = self.study.current(number, order)
                if step is None or step.kind != "demonstration":
                    break  # keep it until the participant reaches a demonstration
                try:
                    self.study.import_recording(number, order, entry)
                    outcome, why = "imported", ""
                except (AsqError, Conflict) as exc:
                    outcome, why = "rejected", str(exc)
                target = inbox / outcome
                target.mkdir(exist_ok=True)
                moved = target / entry.name
                if moved.exists():
                    moved = target / f"{entry.stem}-{time.time_ns()}{entry.suffix}"
                shutil.move(str(entry), str(moved))
                if why:
                    moved.with_name(moved.name + ".txt").write_text(why + "\n")
                log.warning("participant %d: %s %s%s", number, outcome, entry.name, f" ({why})" if why else "")
                done.append((number, entry.name, outcome))
        return done
