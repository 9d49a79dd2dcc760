"""Recordings in: ROS 2 bags in both storage formats (written here with rosbags), CSV, NPZ, and every refusal."""

import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.recordings import Recording, read_recording, resample, split_at_pauses

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

STORE = get_typestore(Stores.ROS2_HUMBLE)
JOINTS = tuple(f"fr3_joint{i}" for i in range(1, 8))


def write_bag(path, t, q, names=JOINTS, topic="/joint_states", storage=StoragePlugin.SQLITE3, extra=()):
    """A bag of sensor_msgs/JointState at the given times (header stamps), plus finger joints as a real arm sends."""
    types = STORE.types
    state, header, stamp = (types["sensor_msgs/msg/JointState"], types["std_msgs/msg/Header"],
                            types["builtin_interfaces/msg/Time"])
    with Writer(path, version=9, storage_plugin=storage) as writer:
        connection = writer.add_connection(topic, state.__msgtype__, typestore=STORE)
        for name, msgtype in extra:
            writer.add_connection(name, msgtype, typestore=STORE)
        for time, row in zip(t, q):
            ns = int(round(time * 1e9))
            msg = state(header=header(stamp=stamp(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=""),
                        name=[*names, "fr3_finger_joint1"], position=np.append(row, 0.04),
                        velocity=np.zeros(len(names) + 1), effort=np.zeros(len(names) + 1))
            writer.write(connection, ns, STORE.serialize_cdr(msg, state.__msgtype__))
    return path


def motion(n=200, seconds=2.0, start=10.0):
    t = start + np.linspace(0, seconds, n)
    q = np.outer(np.sin(np.linspace(0, np.pi, n)), np.linspace(0.1, 0.7, 7)) + np.array([0, 0, 0, -1.5, 0, 1.5, 0])
    return t, q


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
@pytest.mark.parametrize("as_file", [False, True])
def test_bags_of_both_formats_read_back(tmp_path, storage, as_file):
    t, q = motion()
    bag = write_bag(tmp_path / "bag", t, q, storage=storage)
    path = next(bag.glob("*.db3" if storage == StoragePlugin.SQLITE3 else "*.mcap")) if as_file else bag
    rec = read_recording(path, JOINTS)
    assert np.allclose(rec.t, t, atol=1e-9) and np.array_equal(rec.q, q) and rec.joint_names == JOINTS


def test_a_panda_bag_is_matched_to_fr3_joints_by_name(tmp_path):
    t, q = motion()
    names = tuple(f"panda_joint{i}" for i in range(1, 8))
    bag = write_bag(tmp_path / "bag", t, q[:, ::-1], names=names[::-1])  # another order too
    assert np.array_equal(read_recording(bag, JOINTS).q, q)


def test_csv_and_npz(tmp_path):
    t, q = motion()
    csv = tmp_path / "log.csv"
    csv.write_text("time," + ",".join(JOINTS[::-1]) + "\n"
                   + "".join(f"{float(a)!r}," + ",".join(repr(float(v)) for v in row[::-1]) + "\n" for a, row in zip(t, q)))
    assert np.array_equal(read_recording(csv, JOINTS).q, q)
    np.savez(tmp_path / "rec.npz", t=t, q=q)
    assert np.array_equal(read_recording(tmp_path / "rec.npz", JOINTS).t, t)


def bad_bag(tmp_path, kind):
    t, q = motion(20)
    if kind == "missing topic":
        return write_bag(tmp_path / "b", t, q, topic="/franka/joint_states",
                         extra=[("/tf", "tf2_msgs/msg/TFMessage")]), "has no topic '/joint_states'; its topics: " \
                                                                     "/franka/joint_states, /tf"
    if kind == "joints missing":
        return write_bag(tmp_path / "b", t, q[:, :6], names=JOINTS[:6]), "joints missing: fr3_joint7"
    if kind == "one sample":
        return write_bag(tmp_path / "b", t[:1], q[:1]), "1 sample(s); a demonstration needs at least 2"
    if kind == "timestamps not increasing":
        t2 = t.copy()
        t2[5] = t2[4]
        return write_bag(tmp_path / "b", t2, q), "timestamps are not increasing at sample 5"
    if kind == "NaN":
        q2 = q.copy()
        q2[3, 2] = np.nan
        return write_bag(tmp_path / "b", t, q2), "sample 3 has a NaN"
    bag = write_bag(tmp_path / "b", t, q, storage=StoragePlugin.MCAP)
    mcap = next(bag.glob("*.mcap"))
    if kind == "truncated bag":
        mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    else:
        data = bytearray(mcap.read_bytes())
        data[20:200] = b"\xff" * 180
        mcap.write_bytes(bytes(data))
    return mcap, "cannot be read (truncated or corrupt?)"


@pytest.mark.parametrize("kind", ["missing topic", "joints missing", "one sample", "timestamps not increasing", "NaN",
                                  "truncated bag", "corrupt bag"])
def test_bad_bags_are_one_line_errors(tmp_path, kind):
    path, message = bad_bag(tmp_path, kind)
    with pytest.raises(AsqError) as caught:
        read_recording(path, JOINTS)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_bad_csv_and_npz(tmp_path):
    (tmp_path / "a.csv").write_text("stamp,fr3_joint1\n0,1\n")
    with pytest.raises(AsqError, match="no time column"):
        read_recording(tmp_path / "a.csv", JOINTS)
    np.savez(tmp_path / "b.npz", t=np.arange(3.0))
    with pytest.raises(AsqError, match="needs arrays 't' and 'q'"):
        read_recording(tmp_path / "b.npz", JOINTS)
    (tmp_path / "c.txt").write_text("x")
    with pytest.raises(AsqError, match="not a bag"):
        read_recording(tmp_path / "c.txt", JOINTS)
    t, q = motion(10)
    np.savez(tmp_path / "d.npz", t=t, q=np.column_stack([q, np.zeros(10)]), names=list(JOINTS))
    with pytest.raises(AsqError, match="7 names for the 8 columns of q"):
        read_recording(tmp_path / "d.npz", JOINTS)
    (tmp_path / "folder").mkdir()
    with pytest.raises(AsqError, match="is a folder but not a ROS 2 bag"):
        read_recording(tmp_path / "folder", JOINTS)


def test_a_finger_is_never_taken_for_a_joint(tmp_path):
    t, q = motion(10)
    np.savez(tmp_path / "r.npz", t=t, q=q, names=["finger_1", *[f"joint_{i}" for i in range(2, 8)]])
    with pytest.raises(AsqError, match="joints missing: joint_1"):
        read_recording(tmp_path / "r.npz", tuple(f"joint_{i}" for i in range(1, 8)))


def test_split_at_pauses_and_resample():
    t = np.arange(0, 31, 0.001)
    q = np.zeros((len(t), 7))
    for a, b in [(2, 8), (12, 20), (23, 29)]:
        m = (t >= a) & (t <= b)
        q[m] = np.sin((t[m, None] - a) / (b - a) * np.pi) * np.arange(1, 8) * 0.3
    q += np.random.default_rng(0).normal(scale=1e-4, size=q.shape)  # encoder noise
    pieces = split_at_pauses(Recording(t, q, JOINTS, "r"), 1.0)
    assert [(round(p.t[0]), round(p.t[-1])) for p in pieces] == [(2, 8), (12, 20), (23, 29)]
    assert [p.source for p in pieces] == ["r#1", "r#2", "r#3"]
    way = resample(pieces[0], 21)
    assert way.shape == (21, 7) and np.allclose(way[0], q[np.searchsorted(t, pieces[0].t[0])], atol=1e-9)
    with pytest.raises(AsqError, match="never moves"):
        split_at_pauses(Recording(t, np.zeros_like(q), JOINTS, "still"), 1.0)
