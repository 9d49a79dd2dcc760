import pytest

from asqrl.errors import AsqError
from asqrl.files import atomic_write, read_feature_csv


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "out.csv"
    path.write_text("saved before\n")

    def broken(handle):
        handle.write("half a line")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(path, broken)
    assert path.read_text() == "saved before\n"
    assert list(tmp_path.iterdir()) == [path]


def test_reads_a_feature_csv(tmp_path):
    path = tmp_path / "f.csv"
    path.write_text("a,b\n1,2\n3.5,-4e-1\n\n")
    names, values = read_feature_csv(path)
    assert names == ["a", "b"] and values.tolist() == [[1.0, 2.0], [3.5, -0.4]]


@pytest.mark.parametrize("text,message", [
    ("", "is empty"),
    ("a,b\n", "no rows"),
    ("a,b\n1,x\n", "line 2, column 'b': 'x' is not a number"),
    ("a,b\n\n1,2\n\n3,x\n", "line 5, column 'b': 'x' is not a number"),  # blank lines still count
    ("\na,b\n1,2,3\n", "line 3: 3 cells, expected 2"),
    ("a,b\n1,nan\n", "not a finite number"),
    ("a,b\n1,inf\n", "not a finite number"),
    ("a,b\n1\n", "1 cells, expected 2"),
    ("1,2\n3,4\n", "header"),
    ("a,a\n1,2\n", "repeats"),
])
def test_bad_csv(tmp_path, text, message):
    path = tmp_path / "f.csv"
    path.write_text(text)
    with pytest.raises(AsqError, match=message):
        read_feature_csv(path)


def test_missing_file(tmp_path):
    with pytest.raises(AsqError, match="does not exist"):
        read_feature_csv(tmp_path / "nope.csv")


def test_outputs_get_the_usual_file_mode(tmp_path):
    import os
    import stat

    from asqrl.files import UMASK

    atomic_write(tmp_path / "out.json", lambda f: f.write("{}"))
    assert stat.S_IMODE(os.stat(tmp_path / "out.json").st_mode) == 0o666 & ~UMASK


def text_opened_without_an_encoding(root):
    """Every call in ``root``'s Python files that opens a file as text without ``encoding=`` (builtin ``open``
    without a ``b`` mode, ``Path.read_text``/``write_text``, a ``subprocess`` run with ``text=True``): each
    one would read or write in the locale's encoding, ASCII under ``LC_ALL=C``."""
    import ast
    from pathlib import Path

    found = []
    for path in sorted(Path(root).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call) or any(k.arg == "encoding" for k in node.keywords):
                continue
            func = node.func
            name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""
            mode = node.args[1] if len(node.args) > 1 else next((k.value for k in node.keywords if k.arg == "mode"),
                                                                None)
            binary = isinstance(mode, ast.Constant) and "b" in str(mode.value)
            text_run = any(k.arg in ("text", "universal_newlines") for k in node.keywords)
            if (name == "open" and isinstance(func, ast.Name) and not binary) or name in ("read_text", "write_text") \
                    or (name in ("run", "Popen", "check_output") and text_run):
                found.append(f"{path.relative_to(root)}:{node.lineno}")
    return found


def test_every_text_file_in_the_package_is_opened_as_utf_8():
    """The source itself says ``encoding="utf-8"`` wherever it opens a file as text (the locale test in
    tests/study/test_text.py runs the main paths under ``LC_ALL=C``; this one covers every call)."""
    import asqrl
    from pathlib import Path

    assert text_opened_without_an_encoding(Path(asqrl.__file__).parent) == []
