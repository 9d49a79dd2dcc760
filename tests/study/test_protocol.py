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
def protocol(tmp_path, capsys):
    path = tmp_path / "study.toml"
    assert main(["study", "init", "--out", str(path)]) == 0
    said = capsys.readouterr().out
    made = load_protocol(path)
    # the consent screen's information is a placeholder to replace, and init says so
    assert made.placeholders == ["information"] and "[study] information: replace the placeholder" in said
    return made


def test_init_counts_in_words_one_task_not_1_tasks(tmp_path, capsys, monkeypatch):
    import asqrl.study.protocol as protocol_module

    paper = default_protocol()
    one = paper.replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
    for name in ("familiarisation", "human"):  # the laptop's task alone
        start = one.index(f'[[tasks]]\nname = "{name}"')
        one = one[:start] + one[one.index("[[tasks]]", start + 1):]
    monkeypatch.setattr(protocol_module, "default_protocol", lambda *args: one)
    assert main(["study", "init", "--out", str(tmp_path / "one.toml")]) == 0
    said = capsys.readouterr().out
    assert "1 task, 1 demonstration each" in said and "3 conditions" in said and "steps per participant" in said
    monkeypatch.setattr(protocol_module, "default_protocol", lambda *args: paper)
    assert main(["study", "init", "--out", str(tmp_path / "paper.toml")]) == 0
    assert "3 tasks, 3 demonstrations each" in capsys.readouterr().out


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


FIVE = "unguided,rollout,explanation,visual,askfirst"


@pytest.fixture
def five(tmp_path):
    path = tmp_path / "five.toml"
    assert main(["study", "init", "--out", str(path), "--conditions", FIVE]) == 0
    return load_protocol(path)


def test_init_writes_the_named_conditions(five, tmp_path, capsys):
    assert five.condition_names == ("Unguided", "Rollout", "Explanation", "Visual", "Ask-first")
    visual, ask = five.condition("Visual"), five.condition("Ask-first")
    assert visual.visual and not visual.ask and visual.names_feature
    assert ask.ask == "Does {feature} matter for this task?" and not ask.visual and ask.names_feature
    assert ask.question("distance to the laptop") == "Does distance to the laptop matter for this task?"
    assert not any(five.condition(c).visual or five.condition(c).ask for c in ("Unguided", "Rollout", "Explanation"))
    assert five.naming_conditions == ("Explanation", "Visual", "Ask-first")
    assert "in five modes" in five.instructions
    # the paper's three in another order, and only two
    path = tmp_path / "two.toml"
    assert main(["study", "init", "--out", str(path), "--conditions", "askfirst,unguided"]) == 0
    assert load_protocol(path).condition_names == ("Ask-first", "Unguided")
    assert "in two modes" in load_protocol(path).instructions
    assert default_protocol(conditions=["unguided", "rollout", "explanation"]) == default_protocol()
    capsys.readouterr()
    for bad, message in (("unguided,telepathy", "no condition 'telepathy' (choose from unguided, rollout, "
                                                "explanation, visual, askfirst)"),
                         ("visual", "at least two conditions"),
                         ("visual,rollout,Visual", "condition 'visual' is named twice")):
        assert main(["study", "init", "--out", str(tmp_path / "bad.toml"), "--conditions", bad]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "bad.toml").exists()
    # the display names are accepted as they are spelled in the study file
    assert main(["study", "init", "--out", str(tmp_path / "names.toml"), "--conditions", "Ask-first,Unguided"]) == 0
    assert load_protocol(tmp_path / "names.toml").condition_names == ("Ask-first", "Unguided")


def test_the_new_condition_fields_are_checked_by_name():
    for field_name, value, message in (("visual", "yes", "conditions\\[0\\]: visual must be true or false"),
                                       ("ask", "  ", "conditions\\[0\\]: ask must be a non-empty yes/no question"),
                                       ("ask", 3, "conditions\\[0\\]: ask must be"),
                                       ("ask", "Does {featur} matter?", "ask must name the feature as \\{feature\\}"),
                                       ("ask", "Does it matter?", "ask must name the feature as \\{feature\\}")):
        data = tomllib.loads(default_protocol())
        data["conditions"][0][field_name] = value
        with pytest.raises(AsqError, match=message):
            parse_protocol(data)


def test_a_name_too_long_for_its_step_keys_or_with_a_slash_is_refused_and_the_longest_allowed_fits_the_api():
    """A 300-character task name was accepted, and then its steps' keys were over the API's 200 characters: no
    participant could answer them. The longest allowed names make keys the API takes."""
    from asqrl.study.protocol import MAX_NAME
    pytest.importorskip("fastapi")
    from asqrl.study.routes.models import Submission

    for table, bad in (("conditions", "L" * (MAX_NAME + 1)), ("tasks", "T" * 300), ("tasks", "cup/laptop")):
        data = tomllib.loads(default_protocol())
        data[table][0]["name"] = bad
        with pytest.raises(AsqError, match=f"{table}\\[0\\]: name must be at most {MAX_NAME} characters with no '/'"):
            parse_protocol(data)
    data = tomllib.loads(default_protocol())
    data["conditions"][0]["name"], data["tasks"][0]["name"] = "C" * MAX_NAME, "T" * MAX_NAME
    protocol = parse_protocol(data)
    keys = [s.key for s in session_steps(protocol, protocol.order_for(0))]
    assert any("C" * MAX_NAME in k and "T" * MAX_NAME in k for k in keys)
    longest = max(keys, key=len)
    Submission(step=longest, answer={})  # the API's model takes it (a key over 200 characters is a 422)


def test_an_ask_first_no_ends_that_task_there(five):
    order = five.order_for(0)
    full = session_steps(five, order)
    asks = [s for s in full if s.kind == "ask"]
    assert [s.task for s in asks] == [t.name for t in five.tasks] and {s.condition for s in asks} == {"Ask-first"}
    for ask in asks:  # each task's question comes just before its request
        after = full[full.index(ask) + 1]
        assert (after.kind, after.condition, after.task) == ("request", "Ask-first", ask.task)
    assert len(full) == 2 + 5 * (1 + 3 * 6 + 1) + 3 + 1
    fewer = session_steps(five, order, {("Ask-first", "laptop")})
    gone = {s.key for s in full} - {s.key for s in fewer}
    assert len(fewer) == len(full) - 6 and {k.split("/")[2] for k in gone} == {"laptop"}
    assert {k.split("/")[3] for k in gone} == {"request", "target", "demonstration", "emphasis"}
    assert any(s.kind == "ask" and s.task == "laptop" for s in fewer)  # the question stays, answered
    # a "no" under a condition that does not ask changes nothing
    assert session_steps(five, order, {("Unguided", "laptop")}) == full


def test_an_ask_answer_is_yes_or_no(five):
    ask = next(s for s in session_steps(five, five.order_for(0)) if s.kind == "ask")
    check_answer(five, ask, {"matters": True})
    check_answer(five, ask, {"matters": False})
    for answer, message in (({"matters": "no"}, "matters = true \\(yes\\) or matters = false \\(no\\), not a text"),
                            ({}, "matters is missing"), ({"matters": True, "why": 1}, "unexpected field 'why'")):
        with pytest.raises(AsqError, match=message):
            check_answer(five, ask, answer)


def _neighbours(orders):
    return Counter((a, b) for order in orders for a, b in zip(order, order[1:]))


@pytest.mark.parametrize("k", range(2, 9))
def test_williams_designs_balance_positions_and_neighbours(k):
    from asqrl.study.protocol import williams

    orders = williams(k)
    assert len(orders) == (k if k % 2 == 0 else 2 * k)
    assert all(sorted(o) == list(range(k)) for o in orders)
    for position in range(k):  # every condition equally often at every position
        assert Counter(o[position] for o in orders) == Counter({c: len(orders) // k for c in range(k)})
    pairs = _neighbours(orders)  # every ordered pair of distinct conditions equally often next to each other
    assert set(pairs) == {(a, b) for a in range(k) for b in range(k) if a != b}
    assert set(pairs.values()) == {1 if k % 2 == 0 else 2}


@pytest.mark.parametrize("k, expected", [(2, 2), (3, 6), (4, 24), (5, 10), (6, 6), (7, 14), (8, 8), (12, 12)])
def test_any_number_of_conditions_is_counterbalanced(k, expected):
    data = tomllib.loads(default_protocol())
    data["conditions"] = [{"name": f"C{i}", "introduction": "Hello.", "prompt": "Show me."} for i in range(k)]
    protocol = parse_protocol(data)
    orders = protocol.orders()
    assert len(orders) == expected and len(set(orders)) == expected
    assert all(sorted(o) == sorted(protocol.condition_names) for o in orders)
    first = Counter(protocol.order_for(i)[0] for i in range(expected))
    assert set(first.values()) == {expected // k}  # a full round of participants: each condition first alike


def test_a_steps_alias_names_its_task_by_its_place_never_its_name(protocol):
    """The page knows a step by its alias: unique in a session, free of the task's name (its feature), and read
    back to its task by whoever holds the study file; the key stays the store's."""
    for order in protocol.orders():
        steps = session_steps(protocol, order)
        aliases = [protocol.alias(s) for s in steps]
        assert len(set(aliases)) == len(steps)
        for step, alias in zip(steps, aliases):
            if not step.task:
                assert alias == step.key and protocol.task_of(alias) is None
                continue
            assert not any(t.name in alias or t.underspecified in alias for t in protocol.tasks), alias
            assert protocol.task_of(alias).name == step.task
    step = session_steps(protocol, protocol.order_for(0))[7]
    assert (step.key, protocol.alias(step)) == ("1/Unguided/familiarisation/demonstration/3",
                                                "1/Unguided/t1/demonstration/3")
    assert protocol.task_of("1/Unguided/t9/request") is None  # no ninth task
