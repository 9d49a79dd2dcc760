"""`asq study export`: what participants typed is safe to open in a spreadsheet, numbers stay numbers, and
participants and answers come from one read transaction."""

import csv
import sqlite3

from asqrl.study.export import export
from asqrl.study.protocol import Step, default_protocol
from asqrl.study.store import Store

ORDER = ("Unguided", "Rollout", "Explanation")
DEMO = Step("demonstration", 1, "Unguided", "laptop", 1)


def read(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def study_db(path):
    store = Store(path)
    store.set_meta("protocol", default_protocol())
    return store


def a_participant(store, gender, reason):
    number, _ = store.add_participant(ORDER)
    store.record(number, Step("demographics"), {"age": 30, "gender": gender, "robot_experience": 2})
    store.record(number, DEMO, {"t": [0.0, 1.0], "q": [[0.0] * 7, [0.1] * 7], "source": "sim", "target": "B",
                                "duration_s": 1.0, "features": {"laptop": -0.31, "table": 2.5e-12, "human": -7,
                                                                "coffee": 0.0}})
    store.record(number, Step("tlx", 1, "Unguided"), {s: 5 for s in ("mental", "physical", "temporal", "performance",
                                                                    "effort", "frustration")})
    store.record(number, Step("preference"), {"preference": "Rollout", "reason": reason})
    return number


def test_what_participants_typed_is_neutralised_and_numbers_are_not(tmp_path):
    store = study_db(tmp_path / "study.sqlite")
    reasons = ["+1", "@SUM(1)", "-2+3", "\tx", "\rx", "'quoted", "fine, -ish", ""]
    gender = '=HYPERLINK("http://x","y")'
    for reason in reasons:
        a_participant(store, gender, reason)
    export(store, tmp_path / "out")
    people = read(tmp_path / "out" / "participants.csv")
    assert [p["gender"] for p in people] == ["'" + gender] * len(reasons)  # CSV quoting as usual round-trips it
    assert [p["preference_reason"] for p in people] == ["'+1", "'@SUM(1)", "'-2+3", "'\tx", "'\rx", "''quoted",
                                                        "fine, -ish", ""]
    # taking off the one leading quote gives back exactly what was typed
    assert [p["preference_reason"][1:] if p["preference_reason"].startswith("'") else p["preference_reason"]
            for p in people] == reasons
    assert all(p["age"] == "30" and p["preference"] == "Rollout" for p in people)
    demos = read(tmp_path / "out" / "demonstrations.csv")
    assert (demos[0]["laptop"], demos[0]["table"], demos[0]["human"], demos[0]["coffee"]) == ("-0.31", "2.5e-12",
                                                                                             "-7", "0")
    assert float(demos[0]["laptop"]) == -0.31  # numeric columns with negative values: unchanged, still numbers
    assert {d["source"] for d in demos} == {"browser"}  # recorded as "sim" by an earlier version: today's name
    assert read(tmp_path / "out" / "tlx.csv")[0]["raw_tlx"] == "5"
    raw = (tmp_path / "out" / "participants.csv").read_text()
    assert "\n1,Unguided+Rollout+Explanation,30,\"'=HYPERLINK(\"\"http://x\"\",\"\"y\"\")\",2,Rollout,'+1," in raw
    store.close()


def test_the_export_reads_participants_and_answers_in_one_transaction(tmp_path):
    """Another connection adds a participant and their demographics between the export's two reads: the
    export is the database from before that write, whole (the two reads of old gave an answer whose
    participant the export had not read)."""
    store = study_db(tmp_path / "study.sqlite")
    a_participant(store, "f", "because")
    other = sqlite3.connect(tmp_path / "study.sqlite", isolation_level=None)
    reads = []

    def between(sql):
        if sql.lstrip().upper().startswith("SELECT") and "answers" in sql:
            reads.append(sql)
            if len(reads) == 2:
                other.execute("BEGIN IMMEDIATE")
                other.execute("INSERT INTO participants (number, token, conditions, created) "
                              "VALUES (2, 'late', '[\"Unguided\", \"Rollout\", \"Explanation\"]', 0)")
                other.execute("INSERT INTO answers (participant, step, kind, position, condition, task, demo, "
                              "answer, created) VALUES (2, 'demographics', 'demographics', 0, '', '', 0, "
                              "'{\"age\": 40, \"gender\": \"m\", \"robot_experience\": 1}', 0)")
                other.execute("COMMIT")

    reader = store._reader()  # reads go through this thread's read-only connection
    reader.set_trace_callback(between)
    counts = export(store, tmp_path / "out")
    reader.set_trace_callback(None)
    assert len(reads) == 2 and counts["participants"] == 1
    assert [p["participant"] for p in read(tmp_path / "out" / "participants.csv")] == ["1"]
    assert [p["participant"] for p in store.participants()] == [1, 2]  # the write went in, after the export's read
    assert export(store, tmp_path / "again")["participants"] == 2
    other.close()
    store.close()


def test_a_carriage_return_in_a_cell_keeps_the_csv_whole(tmp_path):
    """Python's csv writer leaves a lone carriage return unquoted when lines end in \\n; write_rows quotes it."""
    from asqrl.files import write_rows

    write_rows(tmp_path / "t.csv", [{"a": "1", "b": "x\ry"}, {"a": "-2", "b": "z"}], ["a", "b"])
    assert read(tmp_path / "t.csv") == [{"a": "1", "b": "x\ry"}, {"a": "-2", "b": "z"}]
    assert (tmp_path / "t.csv").read_bytes() == b'a,b\n"1","x\ry"\n-2,z\n'
