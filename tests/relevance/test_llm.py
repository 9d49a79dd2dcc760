import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.envs import get_environment
from asqrl.errors import AsqError
from asqrl.relevance import load_task, relevance_prior, static_relevance
from asqrl.relevance.cache import ResponseCache
from asqrl.relevance.llm import LLMConfig, LLMRelevance, parse_label
from asqrl.relevance.prompt import feature_prompt

pytest.importorskip("openai")

PAPER = Path(__file__).parents[3] / "shared" / "paper.tex"


@pytest.fixture
def task():
    return get_environment("jaco8").relevance_task()


def asker(server, cache=None, **options):
    config = LLMConfig(model="test-model", base_url=server.url, api_key="k", timeout=5.0, max_retries=2, **options)
    return LLMRelevance(config, cache)


def test_prompt_is_the_papers_word_for_word(task):
    if not PAPER.exists():
        pytest.skip("the paper is not beside this checkout")
    box = re.search(r"\\begin\{promptbox\}(.*?)\\end\{promptbox\}", PAPER.read_text(), re.S).group(1)
    box = box.replace(r"\setlength{\parindent}{1.5em}", "").replace(r"\noindent", "")
    box = box.replace(r"\{", "{").replace(r"\}", "}").replace(r"\_", "_")
    box = box.replace("{feature}", "fork").replace("{feature_description}", "distance from end-effector to fork")
    ours = feature_prompt(task, "fork")
    assert " ".join(ours.split()) == " ".join(box.split())
    assert ours.count("\n\n") == 6  # the paper's seven paragraphs


def test_strict_parsing():
    assert parse_label('{"label": 1}') == 1 and parse_label(' {"label":0}\n') == 0
    for bad in ['{"label": "1"}', '{"label": true}', '{"label": 2}', '{"label": 1, "why": "x"}', "1",
                '```json\n{"label": 1}\n```', ""]:
        with pytest.raises((ValueError, TypeError)):
            parse_label(bad)


def test_correct_labels_one_request_per_feature(llm_server, task):
    result = asker(llm_server).label(task)
    assert result.labels == {"laptop": 1, "table": 1, "human": 1, "coffee": 1,
                             "apple": 0, "bowl": 0, "fork": 0, "marker": 0}
    assert result.errors == {} and result.source == "llm" and result.model == "test-model"
    assert dict(llm_server.requests) == {n: 1 for n in task.names}
    body = llm_server.bodies[0]
    assert body["model"] == "test-model" and body["response_format"] == {"type": "json_object"}
    assert body["messages"][0]["content"] == feature_prompt(task, "laptop")


def test_malformed_answer_is_asked_again(llm_server, task):
    llm_server.script["bowl"] = ["malformed", "bool"]
    result = asker(llm_server).label(task)
    assert result.labels["bowl"] == 0 and not result.errors
    assert llm_server.requests["bowl"] == 3


def test_server_error_then_success(llm_server, task):
    llm_server.script["coffee"] = [500, 500]
    result = asker(llm_server).label(task)
    assert result.labels["coffee"] == 1 and llm_server.requests["coffee"] == 3


def test_time_out_is_retried(llm_server, task):
    llm_server.delay = 2.0
    llm_server.script["human"] = ["sleep"]
    config = LLMConfig(model="m", base_url=llm_server.url, api_key="k", timeout=0.5, max_retries=2)
    result = LLMRelevance(config).label(task)
    assert result.labels["human"] == 1 and llm_server.requests["human"] == 2


def test_time_out_that_never_ends_is_reported_by_name(llm_server, task):
    llm_server.delay = 1.0
    llm_server.script["table"] = ["sleep"] * 10
    config = LLMConfig(model="m", base_url=llm_server.url, api_key="k", timeout=0.3, max_retries=1)
    result = LLMRelevance(config).label(task)
    assert "table" not in result.labels and "timed out" in result.errors["table"]
    assert set(result.labels) == set(task.names) - {"table"}


def test_wrong_schema_that_never_recovers_is_a_clear_per_feature_error(llm_server, task):
    llm_server.script["fork"] = ["schema"] * 10
    result = asker(llm_server).label(task)
    assert "fork" not in result.labels and "fork" not in result.probabilities
    assert "no well-formed answer in 3 attempts" in result.errors["fork"]
    assert "relevant" in result.errors["fork"]
    assert llm_server.requests["fork"] == 3


def test_unreachable_server(task):
    config = LLMConfig(model="m", base_url="http://127.0.0.1:9/v1", api_key="k", timeout=0.5, max_retries=0)
    result = LLMRelevance(config).label(task)
    assert not result.labels and all("cannot reach" in e for e in result.errors.values())


def test_samples_give_majority_and_fraction(llm_server, task):
    llm_server.script["apple"] = ["good", "good"]  # two 0s, then the rule ...
    result = asker(llm_server, samples=3).label(task)
    assert result.probabilities["laptop"] == 1.0 and result.probabilities["apple"] == 0.0
    assert llm_server.requests["laptop"] == 3


def test_cache_answers_a_rerun_without_a_request(llm_server, task, tmp_path):
    cache = ResponseCache(tmp_path / "llm.sqlite")
    first = asker(llm_server, cache).label(task)
    sent = llm_server.total()
    second = asker(llm_server, cache).label(task)
    assert llm_server.total() == sent == 8
    assert second.labels == first.labels and len(cache) == 8
    other = LLMConfig(model="other-model", base_url=llm_server.url, api_key="k")
    LLMRelevance(other, cache).label(task)  # a different model is a different question
    assert llm_server.total() == 16


def test_cache_survives_a_killed_process(tmp_path):
    path = tmp_path / "llm.sqlite"
    code = (
        "import time, sys\n"
        "from asqrl.relevance.cache import ResponseCache\n"
        f"c = ResponseCache({str(path)!r})\n"
        "for i in range(100000):\n"
        "    c.put(str(i), 'e', 'm', 'p' * 1000, i, '{\"label\": 1}')\n"
        "    if i == 20: print('ready', flush=True)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    rows = db.execute("SELECT COUNT(*) FROM answers").fetchone()[0]
    assert rows >= 21
    assert ResponseCache(path).get("20") == '{"label": 1}'


def test_cli_relevance_against_the_server(llm_server, capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("ASQ_CACHE_DIR", str(tmp_path))
    argv = ["relevance", "--env", "jaco8", "--source", "llm", "--base-url", llm_server.url,
            "--model", "test-model", "--api-key", "k", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["labels"]["laptop"] == 1 and out["labels"]["marker"] == 0
    assert out["source"] == "llm" and out["model"] == "test-model" and set(out["probabilities"]) == set(out["labels"])
    assert main(argv) == 0 and llm_server.total() == 8  # the rerun came from the cache
    assert main(argv + ["--no-cache"]) == 0 and llm_server.total() == 16
    capsys.readouterr()
    llm_server.script["fork"] = ["schema"] * 10
    assert main(argv + ["--no-cache"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("asq: error: no label for 1 feature(s): fork:") and err.count("\n") == 1


def test_cli_needs_a_model(capsys, monkeypatch):
    monkeypatch.delenv("ASQ_LLM_MODEL", raising=False)
    assert main(["relevance", "--source", "llm"]) == 2
    assert "ASQ_LLM_MODEL" in capsys.readouterr().err


def test_static_labels_and_the_prior(task):
    relevance = static_relevance(task)
    kept, prior = relevance_prior(relevance, task.names)
    assert kept == ("laptop", "table", "human", "coffee")
    assert np.allclose(prior.p, 0.5)
    unsure = relevance.__class__({**relevance.labels}, {**relevance.probabilities, "human": 0.6}, "llm")
    _, weaker = relevance_prior(unsure, task.names, strength=2.0)
    assert np.isclose(weaker.p[2], 0.5 * 0.6**2)
    with pytest.raises(AsqError, match="strength"):
        relevance_prior(relevance, task.names, strength=-1)


def test_task_file_errors(tmp_path):
    bad = tmp_path / "t.toml"
    bad.write_text('instruction = "x"\n[features.a]\ndescription = "d"\nlabel = 3\n')
    with pytest.raises(AsqError, match="use 0 or 1"):
        load_task(bad)
    bad.write_text('[features.a]\ndescription = "d"\n')
    with pytest.raises(AsqError, match="instruction"):
        load_task(bad)
    bad.write_text('instruction = "x"\n[features.a]\ndescription = "d"\n')
    with pytest.raises(AsqError, match="has no labels"):
        static_relevance(load_task(bad))
