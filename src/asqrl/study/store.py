"""The study's records in SQLite: one file, WAL, a transaction per submission, committed before the answer.

Tables (the schema's version is kept in the database, ``PRAGMA user_version``):

* ``meta``: the study file the data were collected under (``protocol``), whether
  joining by link is open (``joining``: ``open`` | ``closed``), and such;
* ``participants``: number, private token, condition order (``[]`` until they
  consent: the k-th participant to consent gets the k-th order), when added; since
  version 2 also the external IDs of a participant who joined by link
  (``external_id``, unique, and ``study_id``, ``session_id``; NULL for one added by
  the experimenter), and their consent (``agreed`` | ``declined`` | NULL, and when);
  since version 5 the token's SHA-256 (``token_sha256``, unique), by which a
  request's token is found with one index lookup;
* ``answers``: one row per answered step (participant, step key, its kind,
  condition, position, task and demonstration number, the answer as JSON, when);
* ``events`` (version 4): what happened on the way (participant, when, the
  condition, task and demonstration of the screen it happened on, the event, a
  detail): takes recorded, stopped, refused and submitted, grabs of the cup, camera
  resets, screens shown, a target changed, and every explanation shown
  (``explanation text``, ``explanation trace``, ``explanation counterfactual``: see
  :meth:`asqrl.study.session.Study.shown`); since version 5 each row's ``count`` (a
  repeated event kept once, :meth:`Store.log`) and the ``last`` time it happened.

A step is answered at most once (the primary key), so a retried submission can
never duplicate a record; a submission and everything derived from it go in in
one transaction, so a killed server leaves either all of it or none. So do the
two decisions that must not race: a participant bound to an external ID is created
at most once (:meth:`Store.join`), and consent assigns the next order
(:meth:`Store.consent`).
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import AsqError
from ..files import atomic_path
from .protocol import Step

#: each schema version's statements, applied in order to bring a database from the version before up to it
#: (a new table or column is a new version here, never an edit of an old one, so old databases open)
MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        """CREATE TABLE IF NOT EXISTS participants (
            number INTEGER PRIMARY KEY,
            token TEXT NOT NULL UNIQUE,
            conditions TEXT NOT NULL,
            created REAL NOT NULL
        )""",
        """CREATE TABLE IF NOT EXISTS meta (
            key TEXT PRIMARY KEY,
            value TEXT NOT NULL
        )""",
        """CREATE TABLE IF NOT EXISTS answers (
            participant INTEGER NOT NULL REFERENCES participants(number),
            step TEXT NOT NULL,
            kind TEXT NOT NULL,
            position INTEGER NOT NULL,
            condition TEXT NOT NULL,
            task TEXT NOT NULL,
            demo INTEGER NOT NULL,
            answer TEXT NOT NULL,
            created REAL NOT NULL,
            PRIMARY KEY (participant, step)
        )""",
    ),
    2: (  # online recruitment: external IDs (one participant per ID), consent (the order is assigned at consent)
        "ALTER TABLE participants ADD COLUMN external_id TEXT",
        "ALTER TABLE participants ADD COLUMN study_id TEXT",
        "ALTER TABLE participants ADD COLUMN session_id TEXT",
        "ALTER TABLE participants ADD COLUMN consent TEXT CHECK (consent IN ('agreed', 'declined'))",
        "ALTER TABLE participants ADD COLUMN consent_time REAL",
        "CREATE UNIQUE INDEX IF NOT EXISTS participants_external_id ON participants (external_id)",
        """UPDATE participants SET consent = 'agreed', consent_time = (
            SELECT a.created FROM answers a WHERE a.participant = participants.number AND a.kind = 'consent')
           WHERE EXISTS (SELECT 1 FROM answers a WHERE a.participant = participants.number AND a.kind = 'consent')""",
    ),
    3: (  # the experimenter's list (answers and the last one's time per participant) without reading the answers
        "CREATE INDEX IF NOT EXISTS answers_by_participant ON answers (participant, created)",
    ),
    4: (  # what happened on the way to an answer: record, stop, refused takes, grabs, screens (events.csv)
        """CREATE TABLE IF NOT EXISTS events (
            id INTEGER PRIMARY KEY AUTOINCREMENT,
            participant INTEGER NOT NULL REFERENCES participants(number),
            created REAL NOT NULL,
            condition TEXT NOT NULL,
            task TEXT NOT NULL,
            demo INTEGER NOT NULL,
            event TEXT NOT NULL,
            detail TEXT NOT NULL
        )""",
    ),
    5: (  # a participant found by an index on their token's SHA-256 (not a scan of every token); an event repeated
        # in a flood kept as one row with a count (see Store.log); sha256() is the store's own SQL function
        "ALTER TABLE participants ADD COLUMN token_sha256 TEXT",
        "UPDATE participants SET token_sha256 = sha256(token)",
        "CREATE UNIQUE INDEX IF NOT EXISTS participants_token_sha256 ON participants (token_sha256)",
        "ALTER TABLE events ADD COLUMN count INTEGER NOT NULL DEFAULT 1",
        "ALTER TABLE events ADD COLUMN last REAL",
        "UPDATE events SET last = created",
        "CREATE INDEX IF NOT EXISTS events_by_participant ON events (participant, event, id)",
    ),
}
SCHEMA_VERSION = max(MIGRATIONS)
NO_ORDER = "[]"  # a participant's conditions until they consent
REPEAT_WINDOW = 60.0  # s: the participant's last event again (same screen, detail) within it adds to its count
EVENTS_PER_MINUTE = 30  # rows of one event per participant a minute; beyond it, more add to the latest row's count
_PERSON = ("number", "token", "conditions", "created", "external_id", "study_id", "session_id", "consent",
           "consent_time")


#: a new token's characters: digits and lower-case letters without 0/o, 1/l/i, so that a link read off a screen or
#: a printout is typed right (a token made before, of URL-safe base64, still works: tokens are looked up as given)
TOKEN_ALPHABET = "23456789abcdefghjkmnpqrstuvwxyz"
TOKEN_LENGTH = 39  # 39 × log2(31) ≈ 193 bits, as many as the 24 random bytes of the tokens before


def new_token() -> str:
    """A fresh private token (:data:`TOKEN_ALPHABET`, :data:`TOKEN_LENGTH` characters)."""
    return "".join(secrets.choice(TOKEN_ALPHABET) for _ in range(TOKEN_LENGTH))


def token_sha256(token: str) -> str:
    """The key a token is found by (``participants.token_sha256``): its SHA-256 in hex. The token itself stays in
    ``participants.token``, for the experimenter's page to show the private link again."""
    return hashlib.sha256(token.encode()).hexdigest()


class JoinRefused(Exception):
    """An entry link that makes no participant: ``status`` is the HTTP status the web layer answers with."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


class Store:
    """The study database; open it once per process. Writes go through one connection under :attr:`lock`, one
    thread at a time; reads use a read-only connection per thread (WAL: they wait for nobody)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.lock = threading.RLock()  # the writing connection, one thread at a time
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []
        self._readers_lock = threading.Lock()
        try:
            self.db = sqlite3.connect(self.path, timeout=30, isolation_level=None, check_same_thread=False)
        except sqlite3.Error as exc:
            raise AsqError(f"cannot open study database {str(self.path)!r}: {exc}") from None
        try:
            # the version is read before anything is set, so a database this asqrl cannot read is left as it was
            version = self.db.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise AsqError(f"study database {str(self.path)!r} has schema version {version}, newer than this "
                               f"asqrl reads ({SCHEMA_VERSION}): upgrade asqrl")
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            self.db.execute("PRAGMA foreign_keys=ON")
            self.db.create_function("sha256", 1, token_sha256, deterministic=True)  # version 5's backfill
            if version < SCHEMA_VERSION:
                self._migrate(version)
        except sqlite3.DatabaseError as exc:
            self.db.close()
            raise AsqError(f"cannot open study database {str(self.path)!r}: {exc}") from None
        except BaseException:
            self.db.close()
            raise

    def _migrate(self, version: int) -> None:
        """Bring the database from ``version`` up to :data:`SCHEMA_VERSION` in one transaction; a database
        with data in it is first copied beside itself (``NAME.vN.bak``), so nothing recorded can be lost."""
        if version > 0:
            backup = self.path.with_name(f"{self.path.name}.v{version}.bak")
            if not backup.exists():
                try:
                    _copy(self.db, backup)
                except AsqError as exc:
                    raise AsqError(f"cannot copy study database {str(self.path)!r} aside before migrating it: "
                                   f"{exc}") from None
        with self.transaction() as db:
            for target in range(version + 1, SCHEMA_VERSION + 1):
                for statement in MIGRATIONS[target]:
                    db.execute(statement)
            db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """BEGIN IMMEDIATE … COMMIT (or ROLLBACK on any error)."""
        with self.lock:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                yield self.db
                self.db.execute("COMMIT")
            except BaseException:
                if self.db.in_transaction:  # an error in the block, or a COMMIT that failed (disk full, I/O)
                    self.db.execute("ROLLBACK")
                raise

    def _reader(self) -> sqlite3.Connection:
        """This thread's own read-only connection: in WAL mode readers neither wait for the writer nor for each
        other, so a read never queues behind another thread's read or write (each sees the last commit)."""
        db = getattr(self._local, "db", None)
        if db is None:
            db = sqlite3.connect(self.path, timeout=30, isolation_level=None, check_same_thread=False)
            db.execute("PRAGMA query_only=ON")  # (not mode=ro: a read-only connection keeps the -wal file on close)
            self._local.db = db
            with self._readers_lock:
                self._readers.append(db)
        return db

    def _read(self, sql: str, params: tuple = ()) -> list[tuple]:
        return self._reader().execute(sql, params).fetchall()

    def add_participant(self, conditions: tuple[str, ...] | None = None) -> tuple[int, str]:
        """A new participant with a fresh private token; their condition order is assigned when they consent
        (:meth:`consent`), unless ``conditions`` fixes it now."""
        token = new_token()
        order = json.dumps(list(conditions)) if conditions is not None else NO_ORDER
        with self.transaction() as db:
            cursor = db.execute("INSERT INTO participants (token, token_sha256, conditions, created) "
                                "VALUES (?, ?, ?, ?)", (token, token_sha256(token), order, time.time()))
        return int(cursor.lastrowid), token

    def join(self, external_id: str, study_id: str, session_id: str, token: str, default_open: bool,
             refuse_new: str = "") -> dict:
        """The participant bound to ``external_id``, created if there is none (and joining is open).

        In one transaction, so two requests with the same ID at once make one participant (the UNIQUE index
        is the last word). An ID that has joined is resumed only with its token (the one the joining browser
        keeps); anything else is :class:`JoinRefused`, so knowing someone's ID is not enough to take over their
        session. Returns ``{"participant", "token", "resumed"}``; a resumed participant keeps the IDs of their
        first visit. ``refuse_new``: why no participant may be created now, the message of a 429 ("" for none).
        """
        with self.transaction() as db:
            row = db.execute("SELECT number, token FROM participants WHERE external_id = ?",
                             (external_id,)).fetchone()
            if row is not None:
                if not token or not secrets.compare_digest(row[1].encode(), token.encode()):
                    raise JoinRefused(409, "this ID has already joined the study in another browser: to go on, "
                                           "open the private link your experimenter sends you")
                return {"participant": int(row[0]), "token": row[1], "resumed": True}
            if refuse_new:
                raise JoinRefused(429, refuse_new)
            state = db.execute("SELECT value FROM meta WHERE key = 'joining'").fetchone()
            if not (state[0] == "open" if state else default_open):
                raise JoinRefused(403, "joining this study is closed")
            fresh = new_token()
            cursor = db.execute("INSERT INTO participants (token, token_sha256, conditions, created, external_id, "
                                "study_id, session_id) VALUES (?, ?, ?, ?, ?, ?, ?)",
                                (fresh, token_sha256(fresh), NO_ORDER, time.time(), external_id, study_id or None,
                                 session_id or None))
        return {"participant": int(cursor.lastrowid), "token": fresh, "resumed": False}

    def rotate_token(self, participant: int) -> str | None:
        """A fresh private token for the participant (their old link, and the token a joining browser kept,
        stop working); None if there is no such participant."""
        token = new_token()
        with self.transaction() as db:
            changed = db.execute("UPDATE participants SET token = ?, token_sha256 = ? WHERE number = ?",
                                 (token, token_sha256(token), participant)).rowcount
        return token if changed else None

    def consent(self, participant: int, step: Step, answer: dict, order_for) -> tuple[str, ...] | None:
        """Record the participant's agreement and, if they have none yet, assign their condition order
        ``order_for(k)``, ``k`` the number of orders assigned before (so the k-th to consent gets the k-th
        order, and those who decline or never consent take none), all in one transaction. Returns the order;
        None if consent was already recorded or declined (nothing changes)."""
        try:
            with self.transaction() as db:
                row = db.execute("SELECT conditions, consent FROM participants WHERE number = ?",
                                 (participant,)).fetchone()
                if row is None or row[1] is not None:
                    return None
                order = tuple(json.loads(row[0]))
                if not order:
                    index = db.execute("SELECT COUNT(*) FROM participants WHERE conditions != ?",
                                       (NO_ORDER,)).fetchone()[0]
                    order = tuple(order_for(index))
                now = time.time()
                db.execute("UPDATE participants SET conditions = ?, consent = 'agreed', consent_time = ? "
                           "WHERE number = ?", (json.dumps(list(order)), now, participant))
                db.execute("INSERT INTO answers VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                           (participant, step.key, step.kind, step.position, step.condition, step.task, step.demo,
                            json.dumps(answer), now))
        except sqlite3.IntegrityError:
            return None
        return order

    def decline(self, participant: int) -> bool:
        """Record that the participant declined consent (their session ends; they take no order); False if they
        had already agreed (nothing changes), True if they have declined, now or before."""
        with self.transaction() as db:
            row = db.execute("SELECT consent FROM participants WHERE number = ?", (participant,)).fetchone()
            if row is None or row[0] == "agreed":
                return False
            if row[0] is None:
                db.execute("UPDATE participants SET consent = 'declined', consent_time = ? WHERE number = ?",
                           (time.time(), participant))
        return True

    def person(self, participant: int) -> dict | None:
        """One participant's row (their order as a tuple), or None."""
        rows = self._read(f"SELECT {', '.join(_PERSON)} FROM participants WHERE number = ?", (participant,))
        if not rows:
            return None
        return {**dict(zip(_PERSON, rows[0])), "conditions": tuple(json.loads(rows[0][2]))}

    def participant_by_token(self, token: str) -> tuple[int, tuple[str, ...]] | None:
        """The participant whose token this is (their order is () until consent): one row found by the index on
        the token's SHA-256, whatever the number of participants, then the token itself compared in constant time
        (with a stand-in where no row matched, so a miss costs what a hit does)."""
        rows = self._read("SELECT number, token, conditions FROM participants WHERE token_sha256 = ?",
                          (token_sha256(token),))
        number, stored, conditions = rows[0] if rows else (0, token, NO_ORDER)
        same = secrets.compare_digest(stored.encode(), token.encode())
        return (int(number), tuple(json.loads(conditions))) if rows and same else None

    def participants(self) -> list[dict]:
        """Everyone, in order: number, token, conditions ([] before consent), answers recorded, the time of the
        last one (None for none), external IDs (None for a participant added by the experimenter), consent."""
        return _participants(self._reader())

    def answered_steps(self, participant: int) -> set[str]:
        """The keys of the steps one participant has answered (without reading the answers)."""
        return {row[0] for row in self._read("SELECT step FROM answers WHERE participant = ?", (participant,))}

    def answers_of_kind(self, participant: int, kind: str) -> list[dict]:
        """One participant's answers to the steps of one kind (e.g. ``ask``), in answering order: the step's key,
        condition and task, and the answer."""
        rows = self._read("SELECT step, condition, task, answer FROM answers WHERE participant = ? AND kind = ? "
                          "ORDER BY rowid", (participant, kind))
        return [{"step": k, "condition": c, "task": t, "answer": json.loads(a)} for k, c, t, a in rows]

    def answer(self, participant: int, step: str) -> dict | None:
        """One recorded answer, or ``None``."""
        rows = self._read("SELECT answer FROM answers WHERE participant = ? AND step = ?", (participant, step))
        return json.loads(rows[0][0]) if rows else None

    def record(self, participant: int, step: Step, answer: dict) -> bool:
        """Store one answer in its own transaction; False if that step was already answered (nothing changes)."""
        try:
            with self.transaction() as db:
                db.execute("INSERT INTO answers VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                           (participant, step.key, step.kind, step.position, step.condition, step.task, step.demo,
                            json.dumps(answer), time.time()))
        except sqlite3.IntegrityError:
            return False
        return True

    def log(self, participant: int, step: Step | None, event: str, detail: str = "", coalesce: bool = True) -> None:
        """Keep one event of the participant's, on the screen of ``step`` (None: no step, e.g. finished), bounded
        so that a flood of requests cannot write a flood of rows: the same event with the same detail on the same
        screen as the participant's last event, within :data:`REPEAT_WINDOW` seconds of its last time, adds one
        to that row's ``count`` (and moves its ``last``); and past :data:`EVENTS_PER_MINUTE` rows of one event in
        the last minute, any more of it add to the latest such row, whatever their detail. ``coalesce`` False:
        a row of its own whatever came before, for the events the protocol itself bounds (a screen shown, once
        per step, and the explanations it shows), which a fast participant may well log 30 of in a minute."""
        where = (step.condition, step.task, step.demo) if step else ("", "", 0)
        with self.transaction() as db:
            _log(db, participant, where, event, detail, coalesce)

    def events(self) -> list[dict]:
        """Every event, in the order they were kept; ``count`` is how many times it happened (1, or repeats that
        :meth:`log` added to the row) and ``last`` the time of the last of them."""
        keys = ("participant", "time", "condition", "task", "demo", "event", "detail", "count", "last")
        rows = self._read("SELECT participant, created, condition, task, demo, event, detail, count, "
                          "COALESCE(last, created) FROM events ORDER BY id")
        return [dict(zip(keys, r)) for r in rows]

    def change_target(self, participant: int, step: Step, target: str) -> dict | None:
        """Replace the participant's answer to a ``target`` step (a participant who could not reach the first
        choice); the old choice stays in the events. Returns the old answer, None if the step is unanswered."""
        if step.kind != "target":
            raise AsqError("only a target choice can be changed")
        with self.transaction() as db:
            row = db.execute("SELECT answer FROM answers WHERE participant = ? AND step = ?",
                             (participant, step.key)).fetchone()
            if row is None:
                return None
            db.execute("UPDATE answers SET answer = ? WHERE participant = ? AND step = ?",
                       (json.dumps({"target": target}), participant, step.key))
            _log(db, participant, (step.condition, step.task, 0), "target changed",
                 f"{json.loads(row[0]).get('target')} -> {target}")  # bounded as any event is
        return json.loads(row[0])

    def rows(self) -> list[dict]:
        """Every answer of every participant, in participant and answering order."""
        return _answers(self._reader())

    def snapshot(self) -> tuple[list[dict], list[dict]]:
        """:meth:`participants` and :meth:`rows` read in one transaction, so they agree with each other
        whatever another connection (the server, another process) commits meanwhile: every answer's
        participant is among the participants, and each participant's ``answered`` counts their rows."""
        db = self._reader()  # no lock: the writer goes on meanwhile
        db.execute("BEGIN")  # deferred: a read transaction, one snapshot of the WAL for both reads
        try:
            people, answers = _participants(db), _answers(db)
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        return people, answers

    def set_meta(self, key: str, value: str) -> None:
        with self.transaction() as db:
            db.execute("INSERT INTO meta VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                       (key, value))

    def meta(self, key: str) -> str | None:
        rows = self._read("SELECT value FROM meta WHERE key = ?", (key,))
        return rows[0][0] if rows else None

    def integrity(self) -> str:
        return self._read("PRAGMA integrity_check")[0][0]

    def close(self) -> None:
        with self._readers_lock:
            for db in self._readers:
                db.close()
            self._readers.clear()
        self.db.close()


def _participants(db: sqlite3.Connection) -> list[dict]:
    rows = db.execute("SELECT p.number, p.token, p.conditions, COUNT(a.step), MAX(a.created), p.external_id, "
                      "p.study_id, p.session_id, p.consent, p.created FROM participants p "
                      "LEFT JOIN answers a ON a.participant = p.number GROUP BY p.number ORDER BY p.number").fetchall()
    return [{"participant": int(n), "token": t, "conditions": json.loads(c), "answered": int(k), "last_answer": last,
             "external_id": ext, "study_id": sid, "session_id": ses, "consent": consent, "created": created}
            for n, t, c, k, last, ext, sid, ses, consent, created in rows]


def _log(db: sqlite3.Connection, participant: int, where: tuple, event: str, detail: str = "",
         coalesce: bool = True) -> None:
    """:meth:`Store.log`'s row, within the caller's transaction ``db``: ``where`` is the screen's (condition,
    task, demo)."""
    event, detail, now = event[:80], detail[:500], time.time()
    if not coalesce:
        db.execute("INSERT INTO events (participant, created, condition, task, demo, event, detail, count, "
                   "last) VALUES (?, ?, ?, ?, ?, ?, ?, 1, ?)", (participant, now, *where, event, detail, now))
        return
    previous = db.execute("SELECT id, condition, task, demo, event, detail, COALESCE(last, created) FROM events "
                          "WHERE participant = ? ORDER BY id DESC LIMIT 1", (participant,)).fetchone()
    into = previous[0] if previous is not None and tuple(previous[1:6]) == (*where, event, detail) \
        and now - previous[6] < REPEAT_WINDOW else None
    if into is None:
        recent = db.execute("SELECT id, created FROM events WHERE participant = ? AND event = ? "
                            "ORDER BY id DESC LIMIT ?", (participant, event, EVENTS_PER_MINUTE)).fetchall()
        if len(recent) == EVENTS_PER_MINUTE and now - recent[-1][1] < 60:
            into = recent[0][0]
    if into is not None:
        db.execute("UPDATE events SET count = count + 1, last = ? WHERE id = ?", (now, into))
    else:
        db.execute("INSERT INTO events (participant, created, condition, task, demo, event, detail, count, "
                   "last) VALUES (?, ?, ?, ?, ?, ?, ?, 1, ?)", (participant, now, *where, event, detail, now))


def _answers(db: sqlite3.Connection) -> list[dict]:
    rows = db.execute("SELECT participant, step, kind, position, condition, task, demo, answer, created FROM answers "
                      "ORDER BY participant, rowid").fetchall()
    keys = ("participant", "step", "kind", "position", "condition", "task", "demo")
    return [{**dict(zip(keys, r[:7])), "answer": json.loads(r[7]), "time": r[8]} for r in rows]


def _copy(db: sqlite3.Connection, path: Path) -> dict[str, int]:
    """The whole database of ``db`` copied to ``path`` by SQLite's online backup in one step (one consistent
    snapshot, while other connections go on writing), as one self-contained file (rollback journal, no -wal);
    written beside ``path`` and renamed into place only after ``PRAGMA integrity_check`` passes. Returns its
    schema version and how many participants and answers it holds."""
    with atomic_path(path) as tmp:
        copy = sqlite3.connect(tmp, isolation_level=None)
        try:
            db.backup(copy)
            copy.execute("PRAGMA journal_mode=DELETE")
            problems = [row[0] for row in copy.execute("PRAGMA integrity_check")]
            if problems != ["ok"]:
                raise AsqError(f"the copy fails SQLite's integrity check: {'; '.join(problems[:3])}")
            tables = {row[0] for row in copy.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"participants", "answers"} <= tables:
                raise AsqError("it is not a study database (no participants and answers tables)")
            counts = {"schema_version": copy.execute("PRAGMA user_version").fetchone()[0],
                      "participants": copy.execute("SELECT COUNT(*) FROM participants").fetchone()[0],
                      "answers": copy.execute("SELECT COUNT(*) FROM answers").fetchone()[0]}
        finally:
            copy.close()
    return counts


def backup(source: str | os.PathLike[str], out: str | os.PathLike[str], force: bool = False) -> dict[str, int]:
    """Copy the study database ``source`` to ``out`` while the study runs (``asq study backup``).

    SQLite's online backup reads one snapshot of the database, so the copy holds every
    answer committed before it began, and the server goes on writing meanwhile (WAL).
    The source is opened read-only and never changed. ``out`` is written beside itself
    and renamed into place only once the copy passes ``PRAGMA integrity_check``, so an
    interrupted backup never leaves a half-file there; an existing ``out`` is replaced
    only with ``force``. Returns the copy's schema version and its numbers of
    participants and answers.
    """
    source, out = Path(source), Path(out)
    if not source.is_file():
        raise AsqError(f"study database {str(source)!r} does not exist")
    if out.is_dir():
        raise AsqError(f"{str(out)!r} is a folder; give the backup's file name")
    itself = {source.resolve(), *(source.resolve().with_name(source.resolve().name + s) for s in ("-wal", "-shm"))}
    if out.resolve() in itself or (out.exists() and out.samefile(source)):
        raise AsqError(f"the backup {str(out)!r} would replace the study database itself; give another file")
    if out.exists() and not force:
        raise AsqError(f"{str(out)!r} already exists; pass --force to replace it")
    try:
        db = sqlite3.connect(f"{source.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
    except sqlite3.Error as exc:
        raise AsqError(f"cannot open study database {str(source)!r}: {exc}") from None
    try:
        return _copy(db, out)
    except (sqlite3.Error, AsqError) as exc:
        raise AsqError(f"cannot back up study database {str(source)!r}: {exc}") from None
    except OSError as exc:
        raise AsqError(f"cannot write the backup {str(out)!r}: {exc.strerror or exc}") from None
    finally:
        db.close()
