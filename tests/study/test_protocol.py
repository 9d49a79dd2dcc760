import re
import tomllib
from collections import Counter
from pathlib import Path

import pytest

from asqrl.cli import main
from asqrl.errors import AsqError
from asqrl.study.protocol import (
    TLX_SCALES,
    check_answer,
    default_protocol,
    emphasis_category,
    load_protocol,
    parse_protocol,
    raw_tlx,
    session_steps,
)

PAPER = Path(__file__).parents[3] / "shared" / "paper.tex"


@pytest.fixture
def protocol(tmp_path):
    path = tmp_path / "study.toml"
    assert main(["study", "init", "--out", str(path)]) == 0
    return load_protocol(path)


def test_the_protocol_has_the_papers_design(protocol):
    assert protocol.condition_names == ("Unguided", "Rollout", "Explanation")
    assert [(t.name, t.underspecified, t.practice) for t in protocol.tasks] == [
        ("familiarisation", "coffee", True), ("human", "human", False), ("laptop", "laptop", False)]
    assert protocol.demonstrations_per_task == 3 and protocol.targets == tuple("ABCDEFGH")
    assert protocol.environment == "franka" and len(protocol.objectives) == 4
    assert protocol.condition("Rollout").rollout and protocol.condition("Rollout").before_rollout == \
        "This is how I think I should do it"
    assert protocol.condition("Explanation").request("distance to the laptop") == (
        "I am uncertain how to handle distance to the laptop. Show me how best to move to the edge of the table, "
        "focusing on distance to the laptop.")


def _quotes(tex: str) -> list[str]:
    return [re.sub(r"\s+", " ", q) for q in re.findall(r"``(.*?)''", tex, re.S)]


def test_the_words_are_the_papers_word_for_word(protocol):
    if not PAPER.exists():
        pytest.skip("the paper is not beside this checkout")
    tex = PAPER.read_text()
    appendix = tex[tex.index("subsection{User Study Details}"):tex.index("Statistical Methodology")]
    quoted = _quotes(appendix)
    for c in protocol.conditions:
        assert c.introduction in quoted, c.name
    assert "Show me how to move the mug to the edge of the table." in quoted
    assert "Show me how best to move to the edge of the table." in quoted
    assert "This is how I think I should do it," in quoted  # the paper's comma ends its sentence in the text
    explanation = protocol.condition("Explanation").prompt.replace("{feature}", r"\texttt{[feature]}")
    assert explanation[:-1] + "," in quoted  # likewise: "..., focusing on [feature],''"


def test_a_session_runs_every_step_in_order(protocol):
    order = protocol.order_for(4)
    steps = session_steps(protocol, order)
    assert len(steps) == 2 + 3 * (1 + 3 * (2 + 3 + 1) + 1) + 1 == 63
    assert [s.kind for s in steps[:5]] == ["consent", "demographics", "introduction", "request", "target"]
    assert steps[-1].kind == "preference" and steps[-2].kind == "tlx"
    assert [s.condition for s in steps if s.kind == "introduction"] == list(order)
    assert len({s.key for s in steps}) == len(steps)
    assert steps[7].key == f"1/{order[0]}/familiarisation/demonstration/3"


def test_twelve_participants_get_every_order_twice(protocol):
    orders = Counter(protocol.order_for(i) for i in range(12))
    assert len(orders) == 6 and set(orders.values()) == {2}


def test_answers_are_checked_against_their_step(protocol):
    steps = {s.kind: s for s in session_steps(protocol, protocol.order_for(0))}
    check_answer(protocol, steps["demographics"], {"age": 30, "gender": "female", "robot_experience": 4})
    check_answer(protocol, steps["target"], {"target": "C"})
    tlx = {s: 50 for s in TLX_SCALES}
    check_answer(protocol, steps["tlx"], tlx)
    assert raw_tlx({**tlx, "mental": 20}) == 45.0
    check_answer(protocol, steps["consent"], {"agree": False})  # declining is an answer (the session ends)
    bad = [("consent", {"agree": "no"}, "agree = true"),
           ("demographics", {"age": "thirty", "gender": "f", "robot_experience": 4}, "age"),
           ("demographics", {"age": 30, "gender": "f", "robot_experience": 9}, "robot_experience"),
           ("target", {"target": "Z"}, "choose one of A, B"),
           ("tlx", {**tlx, "effort": 52}, "effort must be a whole number from 0 to 100 in steps of 5"),
           ("emphasis", {"emphasised": ["vase"]}, "distinct features"),
           ("preference", {"preference": "Mine"}, "choose one of Unguided, Rollout, Explanation")]
    for kind, answer, message in bad:
        with pytest.raises(AsqError, match=message):
            check_answer(protocol, steps[kind], answer, ("laptop", "table", "human", "coffee"))


def test_a_lab_adds_a_condition_by_editing_the_file(tmp_path):
    text = default_protocol() + '''
[[conditions]]
name = "Picture"
introduction = "The robot will show you a picture of what it does not understand."
prompt = "Show me how best to move to the edge of the table."
'''
    protocol = parse_protocol(tomllib.loads(text))
    assert protocol.condition_names[-1] == "Picture" and len(protocol.orders()) == 24
    assert len(session_steps(protocol, protocol.order_for(23))) == 2 + 4 * 20 + 1


def test_bad_study_files(tmp_path):
    with pytest.raises(AsqError, match="does not exist"):
        load_protocol(tmp_path / "none.toml")
    (tmp_path / "a.toml").write_text("[study\n")
    with pytest.raises(AsqError, match="cannot read study file"):
        load_protocol(tmp_path / "a.toml")
    data = tomllib.loads(default_protocol())
    data["conditions"] = data["conditions"][:1]
    with pytest.raises(AsqError, match="at least two"):
        parse_protocol(data)
    data = tomllib.loads(default_protocol())
    data["study"]["targets"] = ["A", "A"]
    with pytest.raises(AsqError, match="distinct"):
        parse_protocol(data)


def test_init_does_not_overwrite(tmp_path, capsys):
    path = tmp_path / "study.toml"
    path.write_text("mine")
    assert main(["study", "init", "--out", str(path)]) == 2
    assert "exists; give --force" in capsys.readouterr().err and path.read_text() == "mine"


@pytest.mark.parametrize("emphasised, category", [(["laptop"], "underspecified"), (["table"], "other"),
                                                   (["laptop", "coffee"], "both"), ([], "none")])
def test_emphasis_categories(emphasised, category):
    assert emphasis_category(emphasised, "laptop") == category
