from asqrl.features import Feature
from asqrl.query import COMPLETE_MESSAGE, describe, explanation, make_query

FEATS = [Feature("laptop", "distance to the laptop"), Feature("coffee", "the cup's tilt"),
         Feature("human", "distance to the person")]


def test_template_with_one_feature():
    q = make_query(["laptop"], FEATS, "carry the cup to the edge of the table")
    assert q.features == ("laptop",)
    assert q.text == ("I am uncertain how to handle distance to the laptop. Show me how best to carry the cup "
                      "to the edge of the table, focusing on distance to the laptop.")


def test_several_features_read_as_a_list_in_feature_order():
    q = make_query(["human", "laptop"], FEATS, "move")
    assert q.features == ("laptop", "human")
    assert "handle distance to the laptop and distance to the person." in q.text
    assert describe(["a", "b", "c"]) == "a, b and c"


def test_empty_set_asks_nothing():
    assert make_query([], FEATS, "move") is None
    assert explanation(None) == COMPLETE_MESSAGE
    assert "complete" in COMPLETE_MESSAGE
