from dataclasses import dataclass

import numpy as np
import pytest

from asqrl.artefacts import artefact_key
from asqrl.detection import FactorisedPrior
from asqrl.weighting import Rationality

BASE = ("tuning", 1.0, 3, "grid", np.array([0.5, 0.25]), [1, (2, 3)], {"a": 1.0, "b": None}, Rationality(1.0, 0.1),
        FactorisedPrior(np.array([0.5, 0.5])), True)

CHANGES = {
    "a string": (0, "tunin"),
    "a float in its last bit": (1, np.nextafter(1.0, 2.0)),
    "an int": (2, 4),
    "an int for a float": (1, 1),
    "an array in the 10th digit": (4, np.array([0.5 + 1e-10, 0.25])),
    "an array's dtype": (4, np.array([0.5, 0.25], dtype=np.float32)),
    "an array's shape": (4, np.array([[0.5], [0.25]])),
    "a nested list": (5, [1, (2, 4)]),
    "a list for a tuple": (5, [1, [2, 3]]),
    "a dict value": (6, {"a": 1.0, "b": 0}),
    "a dict key": (6, {"a": 1.0, "c": None}),
    "a dataclass field": (7, Rationality(1.0, 0.1 + 1e-12)),
    "a prior in the 10th digit": (8, FactorisedPrior(np.array([0.5, 0.5 + 1e-10]))),
    "a bool": (9, False),
}


def test_the_key_is_stable():
    assert artefact_key(*BASE) == artefact_key(*BASE)
    assert len(artefact_key(*BASE)) == 20


@pytest.mark.parametrize("what", list(CHANGES))
def test_changing_any_input_changes_the_key(what):
    index, value = CHANGES[what]
    changed = list(BASE)
    changed[index] = value
    assert artefact_key(*changed) != artefact_key(*BASE)


def test_arrays_are_read_by_bytes_not_by_repr():
    a, b = np.array([0.5, 0.25]), np.array([0.5 + 1e-10, 0.25])
    assert str(a) == str(b) and artefact_key(a) != artefact_key(b)
    assert artefact_key(np.arange(6).reshape(2, 3)) == artefact_key(np.arange(6).reshape(2, 3).T.copy().T)


def test_opaque_objects_are_refused():
    @dataclass
    class WithFunction:
        f: object

    with pytest.raises(TypeError, match="function"):
        artefact_key(WithFunction(lambda: 1))
    with pytest.raises(TypeError, match="object"):
        artefact_key(object())
