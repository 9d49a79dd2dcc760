"""A zipped bag uploaded with a damaged member is a 422 naming the member (a 500 before), and changes nothing."""

import io
import zipfile

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("rosbags")
from fastapi.testclient import TestClient  # noqa: E402
from test_real_arm import ADMIN, REAL, to_first_demonstration  # noqa: E402
from study_helpers import key_of  # noqa: E402
from test_recordings import motion, write_bag  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from asqrl.study.protocol import parse_protocol  # noqa: E402
from asqrl.study.server import create_app  # noqa: E402
from asqrl.study.store import Store  # noqa: E402

import tomllib  # noqa: E402


@pytest.fixture
def client(tmp_path):
    store = Store(tmp_path / "study.sqlite")
    app = create_app(parse_protocol(tomllib.loads(REAL)), store, get_environment("franka", pairs=60).arm,
                     "admin-secret", REAL)
    yield TestClient(app), store
    store.close()


def zipped(bag, method):
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", method) as archive:
        for path in sorted(bag.iterdir()):
            archive.write(path, f"take/{path.name}")
    return buffer.getvalue()


def damaged(data, member, at):
    """``data`` with 32 bytes of ``member``'s stored bytes flipped from ``at`` (a fraction; its headers intact)."""
    info = zipfile.ZipFile(io.BytesIO(data)).getinfo(member)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + int(info.compress_size * at)
    out = bytearray(data)
    for i in range(start, start + 32):
        out[i] ^= 0x5A
    return bytes(out)


@pytest.mark.parametrize("method,at,why", [(zipfile.ZIP_STORED, 0.5, "Bad CRC-32"),  # zipfile.BadZipFile
                                           (zipfile.ZIP_DEFLATED, 0.0, "while decompressing")])  # zlib.error
def test_a_damaged_member_of_a_zipped_bag_is_a_422_naming_it(client, tmp_path, method, at, why):
    client, store = client
    number, h, view = to_first_demonstration(client)
    bag = write_bag(tmp_path / "bag", *motion(seconds=2.0))
    db3 = next(bag.glob("*.db3")).name
    data = zipped(bag, method)
    url = f"/api/admin/participants/{number}/recording?kind=zip"
    before = store.rows()
    reply = client.post(url, content=damaged(data, f"take/{db3}", at), headers=ADMIN)
    assert reply.status_code == 422, reply.text
    detail = reply.json()["detail"]
    assert repr(db3) in detail and "damaged" in detail and why in detail and "\n" not in detail
    assert store.rows() == before and client.get("/api/session", headers=h).json()["key"] == view["key"]
    reply = client.post(url, content=data, headers=ADMIN)  # the same bag, undamaged
    assert reply.status_code == 200, reply.text
    assert store.answer(number, key_of(view["key"]))["source"] == "bag"
