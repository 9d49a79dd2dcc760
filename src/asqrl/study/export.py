"""The study's data out as tidy CSVs, one row per observation (``asq study export``).

* ``participants.csv``: participant, order (conditions joined by ``+``; empty for one
  who never consented), age, gender, robot_experience, preference, preference_reason,
  external_id, study_id, session_id (the entry link's IDs; empty for a participant
  the experimenter added), consent (agreed | declined | empty: not yet);
* ``demonstrations.csv``: participant, condition, position (1, 2, …), task, demo (1, 2, …),
  target, duration_s, source (browser | bag | simulated; ``sim`` in a database of an earlier
  version is written as ``browser``), one column per feature (the
  trajectory's feature sums), trajectory (the raw samples, a CSV under
  ``trajectories/``);
* ``tlx.csv``: participant, condition, position, the six subscales, raw_tlx (their mean);
* ``emphasis.csv``: participant, condition, position, task, emphasised (features
  joined by ``+``), category (underspecified | other | both | none);
* ``events.csv``: participant, condition, task, demo (the screen's, 0 off a
  demonstration), time (UTC, ISO 8601 to the millisecond), event, detail: each screen
  shown (``screen``, its step key: the time on a screen is the gap to the next
  event of that participant), ``record``, ``stop`` (the take's length and whether it
  passes the checks, or why not), ``redo``, ``refused`` (a take submitted that does not
  pass, with the reason), ``submitted``, ``take interrupted`` (the page was closed or
  reloaded while recording, or another tab took over), ``target changed``, ``grab`` and
  ``release`` of the cup, ``camera reset``, ``explanation text|trace|counterfactual``;
  count and last: an event repeated at once (the same event, detail and screen as the
  participant's event before, within a minute) is one row, ``count`` times, from
  ``time`` to ``last``; so is any event past 30 rows of it a minute (then its detail is
  the first's): a flood of requests cannot write a flood of rows;
* ``explanations.csv``: every explanation shown (:meth:`asqrl.study.session.Study.shown`):
  participant, condition, task, what (``text``: the robot's sentence naming the feature;
  ``trace``: the 3D view's trace coloured by it; ``counterfactual``: the "Show me" pair
  played), detail (the sentence, the feature, or what the page reported), time (as in
  events.csv), one row per screen that showed it;
* ``answers.csv``: each ask-first question's answer: participant, condition, task, feature
  (the task's underspecified one, the question's subject), matters (``yes`` | ``no``: a
  "no" makes the feature irrelevant, its weight fixed at 0, and ends the task), time;
* ``study.toml``: the study file the data were collected under (``asq study analyze``
  reads the tasks, the environment and the initial demonstrations from it);
* ``served.json``: the robot's reward for each task as the server held it (its θ, its
  normalised reward, the pool rows of the initial demonstrations it was learned from, the
  seed, the pool's fingerprint, size and start-goal pairs, and the sample set: see
  :mod:`asqrl.study.baseline`); absent where the server had no environment to learn with.

Only recorded answers are exported, so a participant who has not finished has the
rows of the steps they answered; participants and answers are read in one
transaction, so a server writing meanwhile cannot make them disagree. Every file is
written atomically.

What participants typed (:data:`FREE_TEXT`: ``gender`` and ``preference_reason``) and
the events' details are written safe to open in a spreadsheet (OWASP's CSV-injection
guidance): a cell that starts with ``=``, ``+``, ``-``, ``@``, a tab or a carriage
return, or with a single quote, or that starts with one of ``=+-@`` after leading
whitespace and invisible characters (a space, a NUL, a byte-order mark, a zero-width
space, …: :func:`neutralised`), gets a single quote in front and is otherwise
unchanged, so a spreadsheet shows it as text and never runs it as a formula. The
original is the cell without its first character wherever that is a single quote.
Every other column is written by this code from checked numbers and names, and is left
as it is.

The files are UTF-8. The server refuses any text UTF-8 cannot encode (a lone UTF-16
surrogate), but a database written before it did may hold one: such a character is
written as its escape (``\\ud83d``), so one old answer never stops the export. A
trajectory's file name is built from the condition's and the task's names made safe
(:func:`file_names`).
"""

from __future__ import annotations

import csv
import hashlib
import os
import re
import tomllib
import unicodedata
from collections.abc import Iterable
from datetime import datetime, timezone
from pathlib import Path

from ..errors import AsqError
from ..files import atomic_write, write_rows
from .protocol import TLX_SCALES, emphasis_category, parse_protocol, raw_tlx
from .session import EXPLANATION_EVENT, RENAMED_SOURCES
from .store import Store


#: the columns of participants.csv that hold what a participant typed
FREE_TEXT = ("gender", "preference_reason")
#: a cell starting with one of these is a formula (or may become one) in a spreadsheet; the quote, so that
#: taking off one leading quote always gives back what the participant typed
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r", "'")
#: what a spreadsheet may skip before a formula, or what a person cannot see there: whitespace and
#: controls (NUL, tab, line breaks), format characters (U+FEFF, U+200B..U+200D, U+2060, U+00AD, the
#: direction marks), combining marks with nothing to combine with (U+034F, U+17B4), and the blank letters
#: that are none of these (the Hangul fillers, the braille blank)
_SKIPPED_CATEGORIES = frozenset({"Cc", "Cf", "Zs", "Zl", "Zp", "Mn", "Me"})
_BLANK_LETTERS = frozenset("\u115f\u1160\u3164\uffa0\u2800")


def _invisible(char: str) -> bool:
    return char.isspace() or unicodedata.category(char) in _SKIPPED_CATEGORIES or char in _BLANK_LETTERS


def neutralised(text: str) -> str:
    """``text`` as a spreadsheet shows it and never evaluates it: a single quote in front of a cell that
    starts like a formula (OWASP's CSV injection guidance), or that does after leading whitespace and
    invisible characters (a spreadsheet may trim them, a reader cannot see them), or whose first visible
    character is a formula's in another width (``＝``, U+FF1D: NFKC folds it to ``=``); otherwise unchanged.

    >>> print(neutralised('=HYPERLINK("http://x","y")'), neutralised("-2+3"), neutralised("female"))
    '=HYPERLINK("http://x","y") '-2+3 female
    >>> neutralised(" =1+1"), neutralised("\\ufeff@SUM(A1)") == "'\\ufeff@SUM(A1)", neutralised(" female ")
    ("' =1+1", True, ' female ')
    >>> neutralised("\\uff1d1+1") == "'\\uff1d1+1", neutralised("\\u034f=1") == "'\\u034f=1", neutralised("ä")
    (True, True, 'ä')
    """
    if text.startswith(FORMULA_STARTS):
        return "'" + text
    start = next((i for i, char in enumerate(text) if not _invisible(char)), len(text))
    first = unicodedata.normalize("NFKC", text[start:start + 1])
    return "'" + text if first.startswith(FORMULA_STARTS[:4]) else text


MAX_NAME = 40  # characters of a condition's or a task's name in a file name, before its tag


def file_names(names: Iterable[str]) -> dict[str, str]:
    """Each of ``names`` (the study file's conditions or tasks) as a part of a file name: ASCII letters,
    digits, ``.``, ``_`` and ``-`` only (accents dropped: ``Ü`` is ``U``), no path separator, no ``..``, no
    control character, neither starting nor ending with ``.`` or ``-``, at most :data:`MAX_NAME` characters.
    A name that is already such a part stays as it is; one that had to change, or whose part differs from
    another's only in letter case (one file on Windows or macOS), gets a tag from its original (``-`` and 10 hex
    digits of its SHA-256), so different names never share a file.

    >>> file_names(["Unguided", "Visual", "a/../b", "Tässe"])
    {'Unguided': 'Unguided', 'Visual': 'Visual', 'a/../b': 'a-.-b-900ea8b7e0', 'Tässe': 'Tasse-9db375e954'}
    """
    names = list(dict.fromkeys(names))
    ascii_ = {n: unicodedata.normalize("NFKD", n).encode("ascii", "ignore").decode("ascii") for n in names}
    cleaned = {n: re.sub(r"\.{2,}", ".", re.sub(r"[^A-Za-z0-9._-]+", "-", ascii_[n])).strip(".-")[:MAX_NAME]
               for n in names}
    folded: dict[str, int] = {}
    for part in cleaned.values():
        folded[part.casefold()] = folded.get(part.casefold(), 0) + 1
    return {n: part if part == n and part and folded[part.casefold()] == 1
            else f"{part}-{hashlib.sha256(n.encode('utf-8')).hexdigest()[:10]}".lstrip("-")
            for n, part in cleaned.items()}


def _write(path: Path, columns: list[str], rows: list[dict]) -> None:
    """A table of the export: what UTF-8 cannot encode (only an old database's lone surrogate) is escaped."""
    write_rows(path, rows, columns, errors="backslashreplace")


def export(store: Store, out: str | os.PathLike[str]) -> dict[str, int]:
    """Write the tables (and the trajectories) to ``out``; returns the number of rows of each."""
    text = store.meta("protocol")
    if not text:
        raise AsqError(f"{store.path} records no study file; was it served by `asq study serve`?")
    protocol = parse_protocol(tomllib.loads(text), "the study file stored in the database")
    underspecified = {t.name: t.underspecified for t in protocol.tasks}
    out = Path(out)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    participants, answers = store.snapshot()  # one transaction: no answer without its participant
    people = {p["participant"]: {"participant": p["participant"], "order": "+".join(p["conditions"]),
                                 "external_id": p["external_id"] or "", "study_id": p["study_id"] or "",
                                 "session_id": p["session_id"] or "", "consent": p["consent"] or ""}
              for p in participants}
    demos, tlx, emphasis, features, asked = [], [], [], [], []
    conditions = file_names(row["condition"] for row in answers if row["kind"] == "demonstration")
    tasks = file_names(row["task"] for row in answers if row["kind"] == "demonstration")
    for row in answers:
        answer, who = row["answer"], row["participant"]
        base = {"participant": who, "condition": row["condition"], "position": row["position"]}
        if row["kind"] == "demographics":
            people[who].update(age=answer["age"], gender=answer["gender"], robot_experience=answer["robot_experience"])
        elif row["kind"] == "preference":
            people[who].update(preference=answer["preference"], preference_reason=answer.get("reason", ""))
        elif row["kind"] == "ask":
            asked.append({"participant": who, "condition": row["condition"], "task": row["task"],
                          "feature": underspecified.get(row["task"], ""),
                          "matters": "yes" if answer["matters"] else "no", "time": _iso(row["time"])})
        elif row["kind"] == "tlx":
            tlx.append({**base, **{s: answer[s] for s in TLX_SCALES}, "raw_tlx": f"{raw_tlx(answer):.4g}"})
        elif row["kind"] == "emphasis":
            chosen = answer["emphasised"]
            emphasis.append({**base, "task": row["task"], "emphasised": "+".join(chosen),
                             "category": emphasis_category(chosen, underspecified.get(row["task"], ""))})
        elif row["kind"] == "demonstration":
            name = f"p{who}_{row['position']}_{conditions[row['condition']]}_{tasks[row['task']]}_{row['demo']}.csv"
            q = answer["q"]

            def write_trajectory(handle, t=answer["t"], q=q) -> None:
                out_csv = csv.writer(handle, lineterminator="\n")
                out_csv.writerow(["t", *(f"q{j + 1}" for j in range(len(q[0])))])
                out_csv.writerows([[f"{a:.9f}", *(f"{v:.12g}" for v in row)] for a, row in zip(t, q)])

            atomic_write(out / "trajectories" / name, write_trajectory)
            features = features or list(answer["features"])
            demos.append({**base, "task": row["task"], "demo": row["demo"], "target": answer["target"],
                          "duration_s": f"{answer['duration_s']:.4f}", "source": RENAMED_SOURCES.get(answer["source"], answer["source"]),
                          **{f: f"{v:.10g}" for f, v in answer["features"].items()},
                          "trajectory": f"trajectories/{name}"})
    for person in people.values():
        person.update({c: neutralised(person[c]) for c in FREE_TEXT if c in person})
    _write(out / "participants.csv", ["participant", "order", "age", "gender", "robot_experience", "preference",
                                      "preference_reason", "external_id", "study_id", "session_id", "consent"],
           list(people.values()))
    _write(out / "demonstrations.csv", ["participant", "condition", "position", "task", "demo", "target",
                                        "duration_s", "source", *features, "trajectory"], demos)
    _write(out / "tlx.csv", ["participant", "condition", "position", *TLX_SCALES, "raw_tlx"], tlx)
    events = [{**e, "time": _iso(e["time"]), "last": _iso(e["last"]), "detail": neutralised(e["detail"])}
              for e in store.events()]
    _write(out / "events.csv", ["participant", "condition", "task", "demo", "time", "event", "detail", "count",
                                "last"], events)
    shown = [{"participant": e["participant"], "condition": e["condition"], "task": e["task"],
              "what": e["event"][len(EXPLANATION_EVENT):], "detail": e["detail"], "time": e["time"]}
             for e in events if e["event"].startswith(EXPLANATION_EVENT)]
    _write(out / "explanations.csv", ["participant", "condition", "task", "what", "detail", "time"], shown)
    _write(out / "answers.csv", ["participant", "condition", "task", "feature", "matters", "time"], asked)
    atomic_write(out / "study.toml", lambda handle: handle.write(text))
    served = store.meta("served")
    if served:
        atomic_write(out / "served.json", lambda handle: handle.write(served))
    elif (out / "served.json").exists():  # an earlier export's into the same folder: not this study's
        (out / "served.json").unlink()
    _write(out / "emphasis.csv", ["participant", "condition", "position", "task", "emphasised", "category"], emphasis)
    return {"participants": len(people), "demonstrations": len(demos), "tlx": len(tlx), "emphasis": len(emphasis),
            "events": len(events), "explanations": len(shown), "answers": len(asked)}


def _iso(seconds: float) -> str:
    """A time as UTC ISO 8601 to the millisecond: ``2026-12-15T09:41:02.123Z``."""
    return datetime.fromtimestamp(seconds, timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")
