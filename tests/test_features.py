import pytest

from asqrl.errors import AsqError
from asqrl.features import Feature, feature_mask, join_names


def test_description_defaults_to_name():
    assert Feature("laptop").description == "laptop"


def test_empty_name_is_rejected():
    with pytest.raises(AsqError):
        Feature(" ")


def test_mask_and_unknown_name():
    assert feature_mask(["a", "b", "c"], ["c", "a"]).tolist() == [True, False, True]
    with pytest.raises(AsqError, match="unknown feature 'z'"):
        feature_mask(["a", "b"], ["z"])


def test_join_names():
    assert join_names(["goal", "obstacle"]) == "goal+obstacle"
    assert join_names([]) == ""
