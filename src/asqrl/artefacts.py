"""Naming saved artefacts by what they were made from.

Everything asqrl saves and reuses (reference distributions, tuned β, finished
episodes, generated pools) is named by :func:`artefact_key`, a content hash of
the exact inputs it was built from. The hash reads bytes, never ``repr``: a float
contributes its 8 IEEE-754 bytes and an array its dtype, shape and raw buffer, so
two inputs that differ anywhere (a prior in its 10th digit, one more reference
draw) get different keys, and a stale artefact is never reused.

>>> artefact_key("tuning", 1.0) == artefact_key("tuning", 1.0)
True
>>> a, b = np.array([0.5, 0.25]), np.array([0.5 + 1e-10, 0.25])
>>> str(a) == str(b), artefact_key(a) == artefact_key(b)
(True, False)
"""

from __future__ import annotations

import dataclasses
import hashlib
import struct
from collections.abc import Mapping

import numpy as np

KEY_LENGTH = 20  # hex digits: 80 bits, no accidental collision among a user's artefacts


def _feed(h: "hashlib._Hash", value: object) -> None:
    """Write an unambiguous, type-tagged encoding of ``value`` into ``h``."""
    if value is None:
        h.update(b"N")
    elif isinstance(value, (bool, np.bool_)):
        h.update(b"B1" if value else b"B0")
    elif isinstance(value, (int, np.integer)):
        text = str(int(value)).encode()
        h.update(b"I" + struct.pack("<Q", len(text)) + text)
    elif isinstance(value, (float, np.floating)):
        h.update(b"F" + struct.pack("<d", float(value)))
    elif isinstance(value, str):
        data = value.encode()
        h.update(b"S" + struct.pack("<Q", len(data)) + data)
    elif isinstance(value, bytes):
        h.update(b"Y" + struct.pack("<Q", len(value)) + value)
    elif isinstance(value, np.ndarray):
        if value.dtype == object:
            _feed(h, value.tolist())
            return
        array = np.ascontiguousarray(value)
        header = f"{array.dtype.str}{array.shape}".encode()
        h.update(b"A" + struct.pack("<Q", len(header)) + header + struct.pack("<Q", array.nbytes))
        h.update(array.tobytes())
    elif isinstance(value, (list, tuple)):
        h.update((b"L" if isinstance(value, list) else b"T") + struct.pack("<Q", len(value)))
        for item in value:
            _feed(h, item)
    elif isinstance(value, Mapping):
        items = sorted(value.items(), key=lambda kv: repr(kv[0]))
        h.update(b"M" + struct.pack("<Q", len(items)))
        for k, v in items:
            _feed(h, k)
            _feed(h, v)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = [f for f in dataclasses.fields(value) if f.compare]
        _feed(h, type(value).__qualname__)
        _feed(h, {f.name: getattr(value, f.name) for f in fields})
    else:
        raise TypeError(f"cannot key an artefact on a {type(value).__name__}; pass its data instead")


def artefact_key(*inputs: object) -> str:
    """A short hex content hash of ``inputs`` (numbers, strings, arrays, containers, dataclasses).

    Dataclasses contribute their class name and every field that takes part in
    comparison; callables and other opaque objects are refused with ``TypeError``,
    so that nothing silently drops out of a key.
    """
    h = hashlib.sha256()
    _feed(h, list(inputs))
    return h.hexdigest()[:KEY_LENGTH]
