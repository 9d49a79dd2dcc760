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
