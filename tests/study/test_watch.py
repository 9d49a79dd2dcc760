"""The bag watcher survives any bad entry in a participant's folder: each is rejected once, with its reason,
and every good bag is still imported, of other participants in the same poll and of the same one afterwards."""

import os
import shutil
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("rosbags")
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from test_recordings import motion, write_bag  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from asqrl.study.protocol import default_protocol, parse_protocol  # noqa: E402
from asqrl.study.session import Study  # noqa: E402
from asqrl.study.store import Store  # noqa: E402
from asqrl.study.watch import ABANDONED_S, BagWatcher  # noqa: E402

import tomllib  # noqa: E402

REAL = default_protocol().replace('arm = "simulated"', 'arm = "real"')
ANSWERS = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 2},
           "target": {"target": "B"}}


def _modes_bind() -> bool:
    """Does a file's mode stop this process from reading it? (Not for root, with its capabilities.)"""
    with tempfile.TemporaryDirectory() as folder:
        probe = Path(folder, "probe")
        probe.write_text("x")
        probe.chmod(0)
        try:
            probe.read_text()
        except PermissionError:
            return True
        return False


MODES_BIND = _modes_bind()


@pytest.fixture(scope="module")
def arm():
    return get_environment("franka", pairs=60).arm


@pytest.fixture
def lab(tmp_path, arm):
    """Two participants at their first demonstration, a watcher of ``tmp_path/bags`` and their folders."""
    store = Store(tmp_path / "study.sqlite")
    study = Study(parse_protocol(tomllib.loads(REAL)), store, arm)
    for _ in range(2):
        number, _ = store.add_participant()  # the order comes at consent
        view = study.view(number, ())
        while view["kind"] != "demonstration":
            view = study.submit(number, tuple(view["order"]), view["key"], ANSWERS.get(view["kind"], {}))
    folder = tmp_path / "bags"
    inboxes = [folder / f"participant-{n}" for n in (1, 2)]
    for inbox in inboxes:
        inbox.mkdir(parents=True)
    yield BagWatcher(study, folder), store, inboxes
    store.close()


def settled(path, age=10.0):
    """Make ``path`` (and what it holds) look written ``age`` seconds ago; links themselves, never their targets."""
    old = time.time() - age
    for p in [path, *(path.rglob("*") if path.is_dir() and not path.is_symlink() else [])]:
        os.utime(p, (old, old), follow_symlinks=False)
    return path


def bag_folder(where, seconds=2.0):
    return settled(write_bag(where, *motion(seconds=seconds)))


def bag_file(where, scratch, seconds=2.0):
    bag = write_bag(scratch, *motion(seconds=seconds), storage=StoragePlugin.MCAP)
    shutil.move(next(bag.glob("*.mcap")), where)
    return settled(where)


def demos(store, number):
    return [r["answer"]["duration_s"] for r in store.rows() if r["participant"] == number
            and r["kind"] == "demonstration"]


def reason(inbox, name):
    text = (inbox / "rejected" / f"{name}.txt").read_text()
    assert text.endswith("\n") and text.count("\n") == 1 and name in text
    return text


def dangling_link(inbox, tmp_path):
    (inbox / "take0.mcap").symlink_to(tmp_path / "nowhere.mcap")
    return "take0.mcap", "symbolic link"


def link_out_of_the_folder(inbox, tmp_path):
    (inbox / "take0").symlink_to(bag_folder(tmp_path / "elsewhere", seconds=5.0), target_is_directory=True)
    return "take0", "symbolic link"


def link_inside_a_bag(inbox, tmp_path):
    bag = write_bag(inbox / "take0", *motion(seconds=5.0))
    (bag / "extra.mcap").symlink_to("/etc/hostname")
    settled(bag)
    return "take0", "holds a symbolic link ('extra.mcap')"


def unreadable_file(inbox, tmp_path):
    bag_file(inbox / "take0.mcap", tmp_path / "scratch0", seconds=5.0).chmod(0)
    return "take0.mcap", "cannot be read"


def unreadable_folder(inbox, tmp_path):
    bag = bag_folder(inbox / "take0", seconds=5.0)
    bag.chmod(0o300)  # no reading its list of files (write and search stay, so that it can be moved)
    return "take0", "cannot be read"


def folder_named_like_a_bag_file(inbox, tmp_path):
    (inbox / "x.mcap").mkdir()
    (inbox / "x.mcap" / "half.mcap").write_bytes(b"\x89MCAP0\r\n")
    settled(inbox / "x.mcap", age=ABANDONED_S + 10)
    return "x.mcap", "without metadata.yaml"


def folder_that_never_settles(inbox, tmp_path):
    settled(write_bag(inbox / "take0", *motion(seconds=5.0)), age=ABANDONED_S + 10)
    (inbox / "take0" / "metadata.yaml").unlink()  # the recorder died before it closed the bag
    settled(inbox / "take0", age=ABANDONED_S + 10)
    return "take0", "without metadata.yaml"


def a_pipe(inbox, tmp_path):
    os.mkfifo(inbox / "take0.mcap")  # opening it to read would block the watcher for good
    settled(inbox / "take0.mcap")
    return "take0.mcap", "neither a file nor a folder"


BAD = [dangling_link, link_out_of_the_folder, link_inside_a_bag, unreadable_file, unreadable_folder,
       folder_named_like_a_bag_file, folder_that_never_settles, a_pipe]


@pytest.mark.parametrize("bad", BAD, ids=[b.__name__ for b in BAD])
def test_a_bad_entry_is_rejected_once_and_every_good_bag_still_imported(lab, tmp_path, bad):
    if not MODES_BIND and bad.__name__.startswith("unreadable"):
        pytest.skip("this process reads every file whatever its mode (root): chmod cannot make one unreadable "
                    "(run as another user, or as root without CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH)")
    watcher, store, (one, two) = lab
    name, why = bad(one, tmp_path)
    bag_folder(two / "take1")
    assert sorted(watcher.poll()) == [(1, name, "rejected"), (2, "take1", "imported")]  # one poll: both
    assert why in reason(one, name) and not os.path.lexists(one / name)
    assert os.path.lexists(one / "rejected" / name)  # moved (a link: the link itself), never deleted
    assert demos(store, 1) == [] and demos(store, 2) == [pytest.approx(2.0)]
    bag_file(one / "take2.mcap", tmp_path / "scratch2", seconds=3.0)  # the same participant, afterwards
    assert watcher.poll() == [(1, "take2.mcap", "imported")]
    assert watcher.poll() == []  # rejected once, imported once
    assert demos(store, 1) == [pytest.approx(3.0)]
    if bad is link_out_of_the_folder:
        assert (tmp_path / "elsewhere" / "metadata.yaml").is_file()  # what the link pointed to: untouched


def test_a_folder_still_being_recorded_waits(lab):
    """A folder without metadata.yaml that changed lately is a bag being recorded: it waits, not rejected."""
    watcher, store, (one, two) = lab
    (one / "take0").mkdir()
    (one / "take0" / "take0_0.mcap").write_bytes(b"\x89MCAP0\r\n")
    settled(one / "take0", age=ABANDONED_S / 2)
    assert watcher.poll() == [] and (one / "take0").is_dir() and not (one / "rejected").exists()


def test_a_file_that_vanishes_while_listed_is_let_go(lab, tmp_path, monkeypatch):
    watcher, store, (one, two) = lab
    gone = bag_file(one / "take0.mcap", tmp_path / "scratch0")
    listed = BagWatcher._entries

    def listed_then_vanished(self, inbox):
        found = listed(self, inbox)
        if gone.exists():
            gone.unlink()  # the lab moves it away between the listing and the look at it
        return found

    monkeypatch.setattr(BagWatcher, "_entries", listed_then_vanished)
    bag_folder(two / "take1")
    assert watcher.poll() == [(2, "take1", "imported")]
    bag_file(one / "take2.mcap", tmp_path / "scratch2", seconds=3.0)
    assert watcher.poll() == [(1, "take2.mcap", "imported")] and demos(store, 1) == [pytest.approx(3.0)]


def test_a_file_that_vanishes_while_it_is_read_is_let_go(lab, tmp_path, monkeypatch):
    """The bag is deleted while the reader has it (the reader then says it does not exist): nothing to move,
    and the poll goes on (it used to stop at the move, and with it every other participant's bag)."""
    watcher, store, (one, two) = lab
    gone = bag_file(one / "take0.mcap", tmp_path / "scratch0")
    study = watcher.study
    read = study.import_recording

    def vanishing(number, order, path, joint_map=None):
        if path == gone:
            gone.unlink()
        return read(number, order, path, joint_map)

    monkeypatch.setattr(study, "import_recording", vanishing)
    bag_folder(two / "take1")
    assert watcher.poll() == [(2, "take1", "imported")]
    assert not (one / "rejected").exists() and demos(store, 1) == []
    bag_file(one / "take2.mcap", tmp_path / "scratch2", seconds=3.0)
    assert watcher.poll() == [(1, "take2.mcap", "imported")]


def test_a_reader_that_fails_unexpectedly_rejects_the_bag_once(lab, tmp_path, monkeypatch):
    """Whatever the reader raises (here the PermissionError of a file it may not open), the bag is rejected
    with the error as its reason, not read again on every poll, and the others go on."""
    watcher, store, (one, two) = lab
    bad = bag_file(one / "take0.mcap", tmp_path / "scratch0")
    study = watcher.study
    read = study.import_recording

    def refusing(number, order, path, joint_map=None):
        if path == bad:
            raise PermissionError(13, "Permission denied", str(path))
        return read(number, order, path, joint_map)

    monkeypatch.setattr(study, "import_recording", refusing)
    bag_folder(two / "take1")
    assert sorted(watcher.poll()) == [(1, "take0.mcap", "rejected"), (2, "take1", "imported")]
    assert "PermissionError" in reason(one, "take0.mcap")
    bag_file(one / "take2.mcap", tmp_path / "scratch2", seconds=3.0)
    assert watcher.poll() == [(1, "take2.mcap", "imported")] and watcher.poll() == []


def test_nothing_is_moved_out_of_the_folder_through_a_link_and_nothing_imported_twice(lab, tmp_path):
    """``imported/`` is a link to another folder: the bag is imported, but left where it is (never moved
    through the link) and never imported again; a ``participant-N`` that is a link is not watched."""
    watcher, store, (one, two) = lab
    outside = tmp_path / "outside"
    outside.mkdir()
    (one / "imported").symlink_to(outside, target_is_directory=True)
    bag_file(one / "take0.mcap", tmp_path / "scratch0")
    assert watcher.poll() == [(1, "take0.mcap", "imported")]
    assert (one / "take0.mcap").is_file() and list(outside.iterdir()) == []
    assert watcher.poll() == [] and demos(store, 1) == [pytest.approx(2.0)]  # not a second demonstration
    shutil.rmtree(two)
    elsewhere = tmp_path / "elsewhere"
    bag_folder(elsewhere / "take1")
    two.symlink_to(elsewhere, target_is_directory=True)
    assert watcher.poll() == [] and demos(store, 2) == [] and (elsewhere / "take1").is_dir()


def test_a_broken_bag_is_still_rejected_with_the_readers_reason(lab, tmp_path):
    watcher, store, (one, two) = lab
    (one / "broken.mcap").write_bytes(b"garbage")
    settled(one / "broken.mcap")
    (one / "notes.txt").write_text("left alone")
    assert watcher.poll() == [(1, "broken.mcap", "rejected")]
    assert "cannot be read" in reason(one, "broken.mcap") and (one / "notes.txt").is_file()


def test_the_watcher_never_reads_the_folder_of_one_who_is_not_at_a_demonstration_yet(lab, tmp_path):
    """A good bag waits until its participant reaches a demonstration, and a bad one behind it is rejected."""
    watcher, store, (one, two) = lab
    number, _ = store.add_participant()
    three = one.parent / f"participant-{number}"
    three.mkdir()
    bag_folder(three / "take1")
    (three / "take2.mcap").symlink_to(tmp_path / "nowhere")
    settled(three / "take2.mcap", age=5.0)
    assert watcher.poll() == [(number, "take2.mcap", "rejected")]
    assert (three / "take1").is_dir() and demos(store, number) == []

