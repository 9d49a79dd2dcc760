"""Reading users' files and writing ours safely.

Every output is written to a temporary file in the destination folder and then
renamed over the target, so an interrupted run never leaves a half-written file
and never destroys what was saved before.
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import numpy as np

from .errors import AsqError


def _umask() -> int:
    """The process's umask, read once at import (setting it to read it is not thread-safe later)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


UMASK = _umask()


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix or ".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~UMASK)  # mkstemp makes 0600; outputs get the modes of any other new file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[str]], None], errors: str = "strict") -> None:
    """Write a UTF-8 text file atomically: ``write`` gets the open temporary file. UTF-8 whatever the locale (a
    server under ``LANG=C`` writes the same bytes as a laptop); ``errors`` as for :func:`open` (``strict``: a
    text UTF-8 cannot encode is an error, and the old file stays)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8", errors=errors) as handle:
        write(handle)


def write_rows(path: str | os.PathLike[str], rows: list[dict], columns: list[str] | None = None,
               errors: str = "strict") -> None:
    """A CSV of dict rows (columns: the first row's keys unless given; a missing key is an empty cell),
    written atomically in UTF-8 (``errors`` as for :func:`atomic_write`).

    A row with a carriage return in a cell has every cell quoted: Python's csv writer quotes only the
    characters of its line terminator (``\\n`` here), and an unquoted ``\\r`` would end the line for
    any reader.
    """
    names = columns or list(rows[0])

    def write(handle: IO[str]) -> None:
        plain = csv.writer(handle, lineterminator="\n")
        quoted = csv.writer(handle, lineterminator="\n", quoting=csv.QUOTE_ALL)
        plain.writerow(names)
        for row in rows:
            cells = [row.get(name, "") for name in names]
            (quoted if any(isinstance(c, str) and "\r" in c for c in cells) else plain).writerow(cells)

    atomic_write(path, write, errors)


def read_mapping(path: str | os.PathLike[str], label: str) -> object:
    """Parse a TOML (by suffix) or JSON file; a missing or malformed file raises :class:`AsqError`."""
    path = Path(path)
    if not path.is_file():
        raise AsqError(f"{label} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
        return tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise AsqError(f"cannot read {label}: {exc}") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_feature_csv(path: str | os.PathLike[str], what: str = "file") -> tuple[list[str], np.ndarray]:
    """Read a CSV of trajectory features: a header of names, one numeric row per trajectory.

    Returns the names and an (N, k) float array. Every problem (missing or empty
    file, ragged rows, a non-numeric, NaN or infinite cell, repeated names) raises
    :class:`AsqError` with the file, line and column.
    """
    path = Path(path)
    label = f"{what} {str(path)!r}"
    if not path.exists():
        raise AsqError(f"{label} does not exist")
    if path.is_dir():
        raise AsqError(f"{label} is a folder, not a CSV file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            # keep each row's line in the file, so that errors name it even after blank lines
            numbered = [(reader.line_num, row) for row in reader if any(cell.strip() for cell in row)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise AsqError(f"cannot read {label}: {exc}") from None
    if not numbered:
        raise AsqError(f"{label} is empty")
    lines = [line for line, _ in numbered]
    rows = [row for _, row in numbered]
    names = [cell.strip() for cell in rows[0]]
    if any(not n for n in names):
        raise AsqError(f"{label}: the header has an empty column name")
    if len(set(names)) != len(names):
        raise AsqError(f"{label}: the header repeats a column name")
    if any(_is_number(n) for n in names):
        raise AsqError(f"{label}: the first line must be a header of feature names, got {','.join(names)!r}")
    if len(rows) == 1:
        raise AsqError(f"{label} has a header but no rows")
    values = np.empty((len(rows) - 1, len(names)))
    for r, row in enumerate(rows[1:]):
        if len(row) != len(names):
            raise AsqError(f"{label}, line {lines[r + 1]}: {len(row)} cells, expected {len(names)}")
        for c, cell in enumerate(row):
            try:
                values[r, c] = float(cell)
            except ValueError:
                raise AsqError(f"{label}, line {lines[r + 1]}, column {names[c]!r}: {cell.strip()!r} is not a number") from None
            if not np.isfinite(values[r, c]):
                raise AsqError(f"{label}, line {lines[r + 1]}, column {names[c]!r}: {cell.strip()} is not a finite number")
    return names, values


def as_pool_columns(names: list[str], raw: np.ndarray, order: list[str]) -> np.ndarray:
    """Demonstrations ``raw`` (columns named ``names``) with their columns in the pool's ``order`` of its
    features; a one-line error naming the columns missing and unknown when the two differ."""
    if set(names) != set(order):
        missing = [n for n in order if n not in names]
        extra = [n for n in names if n not in order]
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + ([f"unknown {', '.join(extra)}"] if extra else [])
        raise AsqError(f"the demonstrations' columns differ from the pool's: {'; '.join(parts)}")
    return raw[:, [names.index(n) for n in order]]


def read_table(path: str | os.PathLike[str], what: str = "table") -> dict[str, list[str]]:
    """A CSV with a header as columns of text (name: values); a one-line error for a missing, unreadable or empty
    file."""
    label = f"{what} {str(path)!r}"
    if not Path(path).is_file():
        raise AsqError(f"{label} does not exist")
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.DictReader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise AsqError(f"cannot read {label}: {exc}") from None
    if not rows:
        raise AsqError(f"{label} has no rows")
    return {c: [r[c] for r in rows] for c in rows[0]}
