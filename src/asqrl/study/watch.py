"""A real arm's bags, dropped into a folder, become the participants' demonstrations.

The study file names a folder (``[demonstrations] folder``, relative to the study
file). A recording dropped into ``<folder>/participant-N/`` (a bag folder, or a
``.mcap``/``.db3`` file) is read by the same code as ``asq demos import`` and
recorded as participant N's current demonstration; it is then moved to
``participant-N/imported/``, or to ``participant-N/rejected/`` with a ``.txt`` that
says why. Only names the lab's recorder wrote are read: nothing here comes from a
request.

A bad entry never stops the watcher, nor holds up anyone else's bags: a symbolic
link (dangling or not: the watcher never follows one, so nothing outside the folder
is read, and a ``participant-N`` that is a link is not watched), a bag folder that
holds a link, a pipe, socket or device, an entry that cannot be read, and a folder
that has had no ``metadata.yaml`` and no change for :data:`ABANDONED_S` (not a bag,
or a recording that died) are each moved to ``rejected/`` once, with their reason; a
recording the reader fails on is rejected the same way; an entry that vanishes while
it is looked at is let go. Other files (notes and such) are left where they are.
"""

from __future__ import annotations

import logging
import os
import sqlite3
import stat
import threading
import time
from pathlib import Path

from ..errors import AsqError
from ..files import atomic_write
from .session import Conflict

log = logging.getLogger("asqrl.study")
SETTLE_S = 1.0  # a recording must be unchanged this long before it is read (the recorder may still be writing)
ABANDONED_S = 300.0  # a folder without metadata.yaml, unchanged this long, is not a bag being recorded
BAG_FILES = (".mcap", ".db3")


class _Bad(Exception):
    """An entry the watcher will not read; the message says why (it goes to ``rejected/``)."""


def _inspect(path: Path, now: float) -> str:
    """What one entry of a participant's folder is, never following a link: ``"ignore"`` (not a
    recording), ``"wait"`` (it may still be written) or ``"ready"``; :class:`_Bad` for one to reject.
    :class:`FileNotFoundError` when it is gone, and any other :class:`OSError` when it cannot be read."""
    info = os.lstat(path)
    if stat.S_ISLNK(info.st_mode):
        raise _Bad("is a symbolic link; links are never followed (put the recording itself here)")
    if stat.S_ISREG(info.st_mode):
        if path.suffix not in BAG_FILES:
            return "ignore"
        if not os.access(path, os.R_OK):
            raise _Bad("cannot be read (permission denied)")
        return "ready" if now - info.st_mtime >= SETTLE_S else "wait"
    if not stat.S_ISDIR(info.st_mode):
        raise _Bad("is neither a file nor a folder (a pipe, a socket or a device)")
    newest = info.st_mtime

    def unreadable(exc: OSError) -> None:
        raise exc

    try:
        for root, dirs, files in os.walk(path, onerror=unreadable):  # os.walk never follows a link to a folder
            for name in (*dirs, *files):
                inner = Path(root, name)
                found = os.lstat(inner)
                mode, inside = found.st_mode, str(inner.relative_to(path))
                if stat.S_ISLNK(mode):
                    raise _Bad(f"holds a symbolic link ({inside!r}); links are never followed")
                if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                    raise _Bad(f"holds {inside!r}, which is neither a file nor a folder")
                if stat.S_ISREG(mode) and not os.access(inner, os.R_OK):
                    raise _Bad(f"cannot be read (permission denied: {inside!r})")
                newest = max(newest, found.st_mtime)
    except FileNotFoundError:
        return "wait"  # something in it vanished: it is being written (or moved away); look again next time
    except PermissionError as exc:
        raise _Bad(f"cannot be read ({exc.strerror}: {exc.filename})") from None
    if not (path / "metadata.yaml").is_file():  # rosbag2 writes it when the bag is closed (no link: see above)
        if now - newest >= ABANDONED_S:
            raise _Bad(f"is a folder without metadata.yaml, unchanged for {ABANDONED_S:.0f} s: not a ROS 2 bag, "
                       "or its recording stopped before the bag was closed")
        return "wait"
    return "ready" if now - newest >= SETTLE_S else "wait"


class BagWatcher:
    """Poll ``folder`` every ``interval`` seconds (a thread) and import what has settled."""

    def __init__(self, study, folder: Path, interval: float = 1.0) -> None:
        self.study, self.folder, self.interval = study, Path(folder), interval
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._stuck: set[tuple[str, int, int]] = set()  # entries that could not be moved away: never read again
        self._said: set[str] = set()  # problems of a whole folder, logged once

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

    def _once(self, message: str) -> None:
        if message not in self._said:
            self._said.add(message)
            log.error("bag watcher: %s", message)

    def _entries(self, inbox: Path) -> list[Path]:
        """The entries of one participant's folder, oldest first (by their own time: links are not followed);
        one that vanishes while listed is left out."""
        found = []
        for entry in inbox.iterdir():
            if entry.name in ("imported", "rejected") or entry.name.startswith("."):
                continue
            try:
                found.append((os.lstat(entry).st_mtime, entry.name, entry))
            except FileNotFoundError:
                continue
        return [entry for _, _, entry in sorted(found)]

    def poll(self) -> list[tuple[int, str, str]]:
        """Import every settled recording once and reject every bad entry once; returns (participant, name,
        outcome) for each. No entry stops the others, of this participant or of anyone else."""
        done = []
        orders = {p["participant"]: tuple(p["conditions"]) for p in self.study.store.participants()}
        for number, order in orders.items():
            inbox = self.folder / f"participant-{number}"
            try:
                if inbox.is_symlink():
                    self._once(f"{inbox} is a symbolic link, not watched (links are never followed)")
                    continue
                if not inbox.is_dir():
                    continue
                entries = self._entries(inbox)
            except OSError as exc:
                self._once(f"cannot read {inbox}: {exc.strerror or exc}")
                continue
            importing = True  # a recording waits (and so do the newer ones) until the participant is at a demonstration
            for entry in entries:
                try:
                    outcome = self._one(number, order, inbox, entry, importing)
                except Exception:  # the store, or a bug: this entry stays for the next poll, the others go on
                    log.exception("bag watcher: participant %d, %s", number, entry.name)
                    importing = False
                    continue
                if outcome == "blocked":
                    importing = False
                elif outcome in ("imported", "rejected"):
                    done.append((number, entry.name, outcome))
        return done

    def _one(self, number: int, order: tuple[str, ...], inbox: Path, entry: Path, importing: bool) -> str | None:
        """Look at one entry: import it, reject it, or leave it; returns what was done."""
        try:
            info = os.lstat(entry)
            if (str(entry), info.st_dev, info.st_ino) in self._stuck:
                return None
            state = _inspect(entry, time.time())
        except FileNotFoundError:
            return None  # gone since the folder was listed
        except _Bad as exc:
            return self._move(number, inbox, entry, "rejected", f"{entry.name!r} {exc}")
        except OSError as exc:
            return self._move(number, inbox, entry, "rejected", f"{entry.name!r} cannot be read: {exc.strerror or exc}")
        if state != "ready" or not importing:
            return None
        step, _, _ = self.study.current(number, order)
        if step is None or step.kind != "demonstration":
            return "blocked"  # keep it until the participant reaches a demonstration
        try:
            self.study.import_recording(number, order, entry)
        except (AsqError, Conflict) as exc:
            if not os.path.lexists(entry):
                log.warning("participant %d: %s vanished while it was read", number, entry.name)
                return None
            return self._move(number, inbox, entry, "rejected", str(exc))
        except sqlite3.Error:
            raise  # the store's trouble, not the recording's: it stays, to be read again
        except Exception as exc:  # the reader failed in a way it does not foresee: the recording is the cause
            log.exception("bag watcher: reading %s", entry)
            return self._move(number, inbox, entry, "rejected",
                              f"{entry.name!r} cannot be read: {type(exc).__name__}: {exc}")
        return self._move(number, inbox, entry, "imported", "")

    def _move(self, number: int, inbox: Path, entry: Path, outcome: str, why: str) -> str:
        """Move ``entry`` (a link itself, never what it points to) into ``inbox/outcome/``, with a ``.txt`` of
        ``why``; an entry that cannot be moved is remembered and never read again (its reason is still
        written, where ``outcome/`` is a folder)."""
        target = inbox / outcome
        try:
            if target.is_symlink() or (target.exists() and not target.is_dir()):
                raise OSError(f"{target} is not a folder")  # nothing is moved out of the folder through a link
            target.mkdir(exist_ok=True)
            moved = target / entry.name
            if os.path.lexists(moved):
                moved = target / f"{entry.stem}-{time.time_ns()}{entry.suffix}"
            os.rename(entry, moved)  # within the participant's folder: the entry itself, whatever it is
        except OSError as exc:
            if not os.path.lexists(entry):
                log.warning("participant %d: %s vanished before it was moved to %s/", number, entry.name, outcome)
                return outcome if outcome == "imported" else "vanished"
            try:
                info = os.lstat(entry)
                self._stuck.add((str(entry), info.st_dev, info.st_ino))
            except OSError:
                pass
            log.error("participant %d: %s %s, but it cannot be moved to %s/ (%s); it is left alone from now on",
                      number, entry.name, outcome, outcome, exc)
            if why:
                self._why(target / f"{entry.name}.txt", f"{why} (left where it is: it cannot be moved here: {exc})")
            return outcome
        if why:
            self._why(moved.with_name(moved.name + ".txt"), why)
        log.warning("participant %d: %s %s%s", number, outcome, entry.name, f" ({why})" if why else "")
        return outcome

    @staticmethod
    def _why(path: Path, why: str) -> None:
        """Write the reason beside a rejected entry (replacing, never following, a link of that name)."""
        if path.parent.is_symlink() or not path.parent.is_dir():
            return
        try:
            atomic_write(path, lambda handle: handle.write(why.replace("\n", " ") + "\n"))
        except OSError as exc:
            log.error("bag watcher: cannot write %s (%s)", path, exc)
