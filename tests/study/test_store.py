"""The study's SQLite store: a COMMIT that fails rolls back, schema versions, one-transaction snapshots, and
`asq study backup` (also while a live server takes simulated participants through the study)."""

import sqlite3
import threading
import time

import pytest

from asqrl.errors import AsqError
from asqrl.study.protocol import Step
from asqrl.study.store import MIGRATIONS, SCHEMA_VERSION, Store

ORDER = ("Unguided", "Rollout", "Explanation")
ANSWER = ("INSERT INTO answers (participant, step, kind, position, condition, task, demo, answer, created) "
          "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)")  # columns named: holds whatever columns later versions add


def count(path, table="answers"):
    """Rows of ``table``, read through a connection of its own (read-only)."""
    db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        return db.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]
    finally:
        db.close()


def test_a_commit_that_fails_rolls_back_and_the_store_goes_on(tmp_path):
    store = Store(tmp_path / "study.sqlite")
    with pytest.raises(sqlite3.IntegrityError, match="FOREIGN KEY constraint failed"):
        with store.transaction() as db:
            db.execute("PRAGMA defer_foreign_keys=ON")  # the check moves to COMMIT, which then fails
            db.execute(ANSWER, (99, "consent", "consent", 0, "", "", 0, "{}", 0))
            db.execute("INSERT INTO meta (key, value) VALUES ('written', 'in the failed transaction')")
    assert not store.db.in_transaction  # rolled back, not left open for the next BEGIN to trip on
    assert store.rows() == [] and store.meta("written") is None  # nothing of it was written
    number, _ = store.add_participant(ORDER)
    assert store.record(number, Step("consent"), {"agree": True})
    assert [r["step"] for r in store.rows()] == ["consent"]
    store.close()
    assert count(tmp_path / "study.sqlite") == 1


def test_a_fresh_database_gets_the_current_schema_version(tmp_path):
    store = Store(tmp_path / "study.sqlite")
    assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    tables = {r[0] for r in store.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert {"participants", "answers", "meta"} <= tables
    store.close()
    assert list(tmp_path.glob("*.bak")) == []  # nothing to copy aside: it held nothing


def test_a_newer_database_is_refused_in_one_line_and_left_untouched(tmp_path):
    path = tmp_path / "study.sqlite"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE future (x)")
    db.execute("INSERT INTO future VALUES ('kept')")
    db.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    db.commit()
    db.close()
    before = path.read_bytes()
    with pytest.raises(AsqError, match="newer") as error:
        Store(path)
    assert "\n" not in str(error.value) and f"schema version {SCHEMA_VERSION + 1}" in str(error.value)
    assert path.read_bytes() == before  # not switched to WAL, not migrated: byte for byte as it was
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.sqlite"]


def test_an_older_database_with_data_is_copied_aside_then_migrated(tmp_path):
    if SCHEMA_VERSION == 1:
        pytest.skip("SCHEMA_VERSION is 1: there is no older schema version to migrate from yet")
    for old in range(1, SCHEMA_VERSION):
        path = tmp_path / f"v{old}.sqlite"
        db = sqlite3.connect(path, isolation_level=None)
        for version in range(1, old + 1):
            for statement in MIGRATIONS[version]:
                db.execute(statement)
        db.execute("INSERT INTO participants (token, conditions, created) VALUES ('t', '[\"a\"]', 0)")
        db.execute(f"PRAGMA user_version={old}")
        db.close()
        store = Store(path)
        assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert [p["token"] for p in store.participants()] == ["t"]  # the data came through
        store.close()
        copy = sqlite3.connect(tmp_path / f"v{old}.sqlite.v{old}.bak")
        assert copy.execute("PRAGMA user_version").fetchone()[0] == old
        assert copy.execute("SELECT token FROM participants").fetchall() == [("t",)]
        copy.close()


def test_a_snapshot_is_one_transaction_whatever_another_connection_commits(tmp_path):
    """A second connection commits a participant and their answer between the snapshot's two reads: both
    reads see the database from before it, so every answer has its participant."""
    store = Store(tmp_path / "study.sqlite")
    first, _ = store.add_participant(ORDER)
    store.record(first, Step("consent"), {"agree": True})
    other = sqlite3.connect(tmp_path / "study.sqlite", isolation_level=None)
    reads = []

    def between(sql):  # called as each statement starts: the second read of the answers gets a writer first
        if sql.lstrip().upper().startswith("SELECT") and "answers" in sql:
            reads.append(sql)
            if len(reads) == 2:
                other.execute("BEGIN IMMEDIATE")
                other.execute("INSERT INTO participants (number, token, conditions, created) "
                              "VALUES (7, 'late', '[]', 0)")
                other.execute(ANSWER, (7, "consent", "consent", 0, "", "", 0, "{}", 0))
                other.execute("COMMIT")

    reader = store._reader()  # the snapshot reads through this thread's read connection
    reader.set_trace_callback(between)  # (sqlite3 swallows a callback's exception: the last assert checks)
    people, answers = store.snapshot()
    reader.set_trace_callback(None)
    assert len(reads) == 2
    assert [p["participant"] for p in people] == [first] and [a["participant"] for a in answers] == [first]
    assert {a["participant"] for a in answers} <= {p["participant"] for p in people}
    assert people[0]["answered"] == 1 and not reader.in_transaction
    assert {p["participant"] for p in store.participants()} == {first, 7}  # the write itself went in
    other.close()
    store.close()


def make_study_db(path, participants=2):
    store = Store(path)
    for _ in range(participants):
        number, _ = store.add_participant(ORDER)
        store.record(number, Step("consent"), {"agree": True})
    store.close()


def test_backup_copies_checks_and_refuses_what_it_should(tmp_path, capsys):
    from asqrl.cli import main

    db, out = tmp_path / "study.sqlite", tmp_path / "copies" / "study-backup.sqlite"
    assert main(["study", "backup", "--db", str(tmp_path / "none.sqlite"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("asq: error: ") and "does not exist" in err and err.count("\n") == 1
    assert not out.exists()
    make_study_db(db)
    assert main(["study", "backup", "--db", str(db), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "integrity check ok" in said and "participants 2" in said and "answers 2" in said
    copy = Store(out)
    assert copy.integrity() == "ok" and len(copy.rows()) == 2 and len(copy.participants()) == 2
    copy.close()
    out.write_bytes(b"an older backup")
    assert main(["study", "backup", "--db", str(db), "--out", str(out)]) == 2  # never replaced without --force
    assert "--force" in capsys.readouterr().err and out.read_bytes() == b"an older backup"
    assert main(["study", "backup", "--db", str(db), "--out", str(out), "--force"]) == 0
    assert count(out) == 2
    assert main(["study", "backup", "--db", str(db), "--out", str(db), "--force"]) == 2  # not over itself
    assert "itself" in capsys.readouterr().err and count(db) == 2
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database" * 100)
    assert main(["study", "backup", "--db", str(junk), "--out", str(tmp_path / "junk-copy.sqlite")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert sorted(p.name for p in (tmp_path / "copies").iterdir()) == ["study-backup.sqlite"]  # no temporary left
    assert not (tmp_path / "junk-copy.sqlite").exists()


def test_a_backup_that_fails_leaves_no_file(tmp_path, monkeypatch):
    """A backup interrupted while copying (here: the copy's integrity check fails) leaves neither the file
    nor its temporary, and an existing backup as it was."""
    import asqrl.study.store as store_module

    db, out = tmp_path / "study.sqlite", tmp_path / "study-backup.sqlite"
    make_study_db(db)
    out.write_bytes(b"the last good backup")

    class Interrupted(sqlite3.Connection):
        def backup(self, target, **kwargs):
            raise sqlite3.OperationalError("interrupted")

    real_connect = sqlite3.connect
    monkeypatch.setattr(store_module.sqlite3, "connect", lambda *a, **k: real_connect(*a, **k, factory=Interrupted))
    with pytest.raises(AsqError, match="interrupted"):
        store_module.backup(db, out, force=True)
    monkeypatch.undo()
    assert out.read_bytes() == b"the last good backup"
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("study.sqlite")) == \
        ["study-backup.sqlite"]


@pytest.mark.slow
def test_a_backup_while_the_study_runs_holds_every_answer_acknowledged_before_it(tmp_path):
    """A live server (uvicorn in a thread) takes three simulated participants through the study; in the
    middle, `asq study backup` copies the database. Every answer committed (so acknowledged) before the
    backup started is in the copy, which passes the integrity check and opens with Store."""
    pytest.importorskip("fastapi")
    pytest.importorskip("httpx")
    import tomllib

    from asqrl.cli import main
    from asqrl.envs import get_environment
    from asqrl.study.protocol import default_protocol, parse_protocol, session_steps
    from asqrl.study.server import create_app, running
    from asqrl.study.simulate import simulate

    protocol = parse_protocol(tomllib.loads(default_protocol()))
    total = 3 * len(session_steps(protocol, ORDER))
    db, out = tmp_path / "study.sqlite", tmp_path / "backup.sqlite"
    store = Store(db)
    env = get_environment("franka", pairs=60)
    app = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env)
    with running(app) as url:
        result, failed = {}, []

        def participants():
            try:
                result.update(simulate(url, "admin-secret", 3, pairs=60, concurrent=3))
            except BaseException as exc:  # noqa: BLE001 - reported by the test below
                failed.append(exc)

        sim = threading.Thread(target=participants)
        sim.start()
        deadline = time.monotonic() + 120
        while count(db) < total // 6 and sim.is_alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        before = set(_keys(db))  # acknowledged answers: committed before the server replied
        assert main(["study", "backup", "--db", str(db), "--out", str(out)]) == 0
        sim.join(timeout=300)
    assert not failed, failed
    assert result["took_part_now"] == 3 and count(db) == total  # the study went on and finished
    copied = set(_keys(out))
    assert len(before) >= total // 6 and before <= copied  # nothing acknowledged before the backup is missing
    assert len(copied) < total  # taken in the middle of the study
    copy = Store(out)
    assert copy.integrity() == "ok" and len(copy.rows()) == len(copied)
    copy.close()
    store.close()


def _keys(path):
    db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        return db.execute("SELECT participant, step FROM answers").fetchall()
    finally:
        db.close()


def test_a_flood_of_target_changes_is_bounded_as_every_event_is(tmp_path):
    """2,000 changes of one target choice, A and B in turn (each a real change of the answer): the answer is the
    last choice, and the events keep a bounded number of rows that count all 2,000 (on the base commit: 2,000
    rows, one per change, past the flood rule every other event obeys)."""
    from asqrl.study.store import EVENTS_PER_MINUTE

    store = Store(tmp_path / "study.sqlite")
    number, _ = store.add_participant(ORDER)
    step = Step("target", 1, "Unguided", "human")
    assert store.record(number, step, {"target": "A"})
    with store.lock:
        store.db.execute("PRAGMA synchronous=OFF")
    for k in range(2000):
        assert store.change_target(number, step, "B" if k % 2 == 0 else "A") is not None
    assert store.answer(number, step.key) == {"target": "A"}
    changes = [e for e in store.events() if e["event"] == "target changed"]
    assert len(changes) <= EVENTS_PER_MINUTE + 1 and sum(e["count"] for e in changes) == 2000
    assert changes[0]["detail"] == "A -> B" and changes[1]["detail"] == "B -> A"  # the first ones keep their detail
    store.close()
