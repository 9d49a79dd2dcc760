"""`asq study power`: simulated whole studies, each analysed as `asq study analyze` does."""

import json

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.envs import get_environment
from asqrl.errors import AsqError
from asqrl.study import power as power_module
from asqrl.study.power import (Learner, Plan, sample_sets, served_rewards, simulate_cells, study_improvements,
                               study_streams)
from asqrl.study.protocol import default_protocol, parse_protocol
from asqrl.study.simulate import Model


@pytest.fixture(scope="module")
def setting():
    import tomllib

    protocol = parse_protocol(tomllib.loads(default_protocol()), "the paper's protocol")
    env = get_environment("franka", pairs=60)
    return protocol, env, env.make_pool()


def test_each_improvement_is_the_median_over_repeats_of_plain_learning(setting):
    """One tiny study, three repeats on sample sets of 100: every cell's value is the median of its three
    improvements, each recomputed here by one plain `fit` on that repeat's sample set, against the served reward."""
    from asqrl.evaluation import normalized_reward
    from asqrl.irl import WeightedMaxEntIRL
    from asqrl.weighting import Rationality, demonstration_rationalities

    protocol, env, pool = setting
    plan = Plan(repeats=3, sample_set=100, baseline="served", served=served_rewards(protocol, env, pool))
    model, learner = Model(), Learner.of(env)
    got = study_improvements(protocol, model, learner, pool, plan, 2, range(5, 6), seed=3)
    people, sampling, _ = study_streams(3, 2, 5)
    cells = simulate_cells(protocol, model, learner, pool, 2, people)
    sets = sample_sets(pool, plan, sampling)
    assert len({tuple(s) for s in sets}) == 3  # the repeats differ, so the median is not trivially each one
    assert set(got) == {(5, *k) for k in cells} and len(cells) == 2 * 3 * 2
    names, irl = tuple(pool.names), WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr)
    spread = 0.0
    for key, (own, task, feature) in cells.items():
        served = plan.served[task]
        weights = "asq" if key[1] in protocol.naming_conditions else "uniform"
        init = pool.phi_all[served.rows]
        beta = demonstration_rationalities(names, len(init), len(own), (feature,), Rationality(), weights)
        each = [normalized_reward(irl.fit(np.vstack([init, own]), beta, pool.phi_all[rows]).theta_, pool.phi("test"),
                                  env.theta_star) - served.normalised for rows in sets]
        spread = max(spread, np.ptp(each))
        assert got[(5, *key)] == pytest.approx(float(np.median(each)), abs=1e-9)
    assert spread > 0


def test_studies_have_their_own_sample_sets_and_batching_does_not_matter(setting, monkeypatch):
    protocol, env, pool = setting
    plan = Plan(repeats=2, sample_set=100, baseline="resampled", served=None)
    first, second = (sample_sets(pool, plan, study_streams(0, 4, s)[1]) for s in (0, 1))
    assert not any(np.array_equal(a, b) for a in first for b in second)
    assert not np.array_equal(*first)  # and each repeat its own
    whole = sample_sets(pool, Plan(2, len(pool.indices("train")), "served", None), study_streams(0, 4, 0)[1])
    assert whole == [None, None]  # a split no larger than --samples: every repeat learns on all of it
    tables = []
    for per_task in (4, 1):
        monkeypatch.setattr(power_module, "STUDIES_PER_TASK", per_task)
        tables.append(power_module.power(protocol, Model(), env, pool, [4], simulations=4, sample_set=100,
                                         repeats=1))
    a, b = tables
    assert a[0]["fitted"] == b[0]["fitted"] == 4
    assert a[0]["median_F"] == pytest.approx(b[0]["median_F"], rel=1e-6)  # batched or not, the same studies
    assert a[0]["median_p"] == pytest.approx(b[0]["median_p"], rel=1e-5)


def test_heterogeneity_is_parsed_and_drawn_once_per_participant():
    model = Model.from_study({"simulation": {"beta_spread": 0.5, "relax_spread": 0.25, "identify_spread": 0.2}})
    assert (model.beta_spread, model.relax_spread, model.identify_spread) == (0.5, 0.25, 0.2)
    rng = np.random.default_rng(0)
    people = [model.participant(rng) for _ in range(4000)]
    assert np.std(np.log([p.beta for p in people])) == pytest.approx(0.5, abs=0.02)
    assert np.median([p.beta for p in people]) == pytest.approx(80, rel=0.05)
    assert np.std(np.log([p.relax for p in people])) == pytest.approx(0.25, abs=0.01)
    identify = np.array([p.identify for p in people])
    assert identify.mean() == pytest.approx(0.6, abs=0.01) and identify.std() == pytest.approx(0.2, abs=0.01)
    assert all(p.beta_spread == p.relax_spread == p.identify_spread == 0 for p in people[:5])
    assert people[0].participant(rng) is people[0]  # a participant's parameters are their own: drawn once


def test_no_spread_is_the_model_itself_and_draws_nothing(setting):
    protocol, env, pool = setting
    model = Model.from_study({"simulation": {"beta_spread": 0, "identify_spread": 0.0}})
    assert model == Model()
    rng = np.random.default_rng(7)
    assert model.participant(rng) is model
    assert rng.random() == np.random.default_rng(7).random()  # nothing drawn, so every stream is as before
    a = simulate_cells(protocol, model, env, pool, 3, np.random.default_rng(1))
    b = simulate_cells(protocol, Model(beta_spread=0.8), env, pool, 3, np.random.default_rng(1))
    assert a.keys() == b.keys() and any(not np.array_equal(a[k][0], b[k][0]) for k in a)  # a spread matters


@pytest.mark.parametrize("table, message", [
    ({"beta_spread": -0.5}, "beta_spread must be at least 0"),
    ({"relax_spread": -1}, "relax_spread must be at least 0"),
    ({"identify_spread": 0.5}, "identify_spread must be below"),
    ({"identify": 1.2}, "identify must be a probability"),
    ({"spread": 1.0}, "unknown [simulation] settings: spread"),
    ({"beta_spread": "wide"}, "beta_spread must be a number"),
    ({"ask_error": 1.5}, "ask_error must be a probability"),
    ({"visual_identify": -0.1}, "visual_identify must be a probability"),
])
def test_bad_simulation_settings_are_one_line_errors(table, message, tmp_path, capsys):
    with pytest.raises(AsqError, match=message.replace("[", r"\[").replace("]", r"\]")):
        Model.from_study({"simulation": table})
    settings = "\n".join(f"{k} = {json.dumps(v)}" for k, v in table.items())
    (tmp_path / "study.toml").write_text(default_protocol() + f"\n[simulation]\n{settings}\n")
    assert main(["study", "power", "--study", str(tmp_path / "study.toml"), "--out", str(tmp_path / "p")]) != 0
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


@pytest.mark.parametrize("argv, message", [
    (["--participants", "1,6"], "at least 2"),
    (["--participants", "six"], "whole numbers"),
    (["--alpha", "1.5"], "--alpha must be between 0 and 1"),
    (["--study", "missing.toml"], "does not exist"),
    (["--repeats", "0"], "must be at least 1"),
    (["--baseline", "fresh"], "invalid choice"),
    (["--precision", "float16"], "invalid choice"),
    (["--calibrate", "boldness=1,2"], "--calibrate must be NAME=V1,V2,..."),
    (["--calibrate", "beta=1,x"], "must be numbers separated by commas"),
    (["--calibrate", "beta_spread=-1"], "beta_spread must be at least 0"),
])
def test_power_refuses_bad_input_in_one_line(argv, message, capsys, tmp_path):
    try:
        code = main(["study", "power", "--out", str(tmp_path / "p"), "--pairs", "60", *argv])
    except SystemExit as exit_:  # argparse's usage errors
        code = exit_.code
    assert code != 0
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


@pytest.mark.slow
def test_power_rises_with_participants_and_says_its_error(tmp_path, capsys):
    assert main(["study", "power", "--participants", "2,8", "--simulations", "12", "--pairs", "60", "--out",
                 str(tmp_path / "power"), "--json", "--study", str(_noisy(tmp_path))]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["participants"] for r in rows] == [2, 8] and all(r["simulations"] == 12 for r in rows)
    for r in rows:
        assert r["fitted"] + r["failed"] == 12 and 0 <= r["power"] <= 1
        assert r["mc_se"] == pytest.approx(np.sqrt(r["power"] * (1 - r["power"]) / r["fitted"]))
    assert rows[1]["median_F"] > rows[0]["median_F"]  # more participants, more evidence (the model has an effect)
    assert (tmp_path / "power" / "power.png").is_file() and (tmp_path / "power" / "power.csv").is_file()


def _noisy(folder):
    """A study file whose simulated participants differ widely, so the effect is not found every time."""
    path = folder / "noisy.toml"
    path.write_text(default_protocol() + "\n[simulation]\nbeta = 2.0\nbeta_spread = 2.0\nrelax = 1.0\n")
    return path


@pytest.mark.slow
def test_power_does_not_depend_on_the_executor(tmp_path, capsys):
    tables = []
    for jobs in ("1", "2"):
        assert main(["study", "power", "--participants", "3,4", "--simulations", "4", "--pairs", "60", "--out",
                     str(tmp_path / jobs), "--json", "--jobs", jobs, "--samples", "200", "--repeats", "2"]) == 0
        tables.append(json.loads(capsys.readouterr().out))
    assert tables[0] == tables[1]
    assert all(r["precision"] == "float32" for r in tables[0])  # the command line's default


@pytest.mark.slow
def test_float32_studies_find_what_float64_ones_do(tmp_path, capsys):
    """--precision float32 learns the simulated studies on the float32 engine: the same studies, the same
    verdicts, F within rounding of float64's."""
    tables = []
    for precision in ("float64", "float32"):
        assert main(["study", "power", "--participants", "3,4", "--simulations", "4", "--pairs", "60", "--out",
                     str(tmp_path / precision), "--json", "--samples", "200", "--precision", precision]) == 0
        tables.append(json.loads(capsys.readouterr().out))
    exact, fast = tables
    assert [r["precision"] for r in fast] == ["float32"] * 2
    for x, y in zip(exact, fast):
        assert (x["power"], x["fitted"]) == (y["power"], y["fitted"])
        assert y["median_F"] == pytest.approx(x["median_F"], rel=1e-2)


@pytest.mark.slow
def test_calibrate_reports_the_median_f_of_each_value(tmp_path, capsys):
    assert main(["study", "power", "--participants", "4", "--simulations", "4", "--pairs", "60", "--calibrate",
                 "relax=0.1,1", "--out", str(tmp_path / "c"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["value"] for r in rows] == [0.1, 1.0] and all(r["parameter"] == "relax" for r in rows)
    assert sum(r["closest"] for r in rows) == 1
    best = min(rows, key=lambda r: abs(r["median_F"] - power_module.PAPER_F))
    assert best["closest"] and (tmp_path / "c" / "calibration.csv").is_file()


def test_the_five_conditions_are_simulated_as_their_model_says(setting):
    """Ask-first: truthful answers (every Franka task's feature matters) except at the error rate, a "no" a cell
    without demonstrations; Visual: the shown feature attended with its own probability."""
    import tomllib

    from asqrl.study.simulate import attention

    _, env, pool = setting
    protocol = parse_protocol(tomllib.loads(default_protocol(conditions=(
        "unguided", "rollout", "explanation", "visual", "askfirst"))))
    for error, irrelevant in ((0.0, 0), (1.0, 10 * 2)):
        cells = simulate_cells(protocol, Model(ask_error=error), env, pool, 10, np.random.default_rng(0))
        assert len(cells) == 10 * 5 * 2
        noes = [k for k, v in cells.items() if len(v) > 3 and v[3]]
        assert len(noes) == irrelevant and all(k[1] == "Ask-first" for k in noes)
        assert all(len(cells[k][0]) == 0 for k in noes)
        assert all(len(v[0]) == 3 for k, v in cells.items() if k not in noes)
    rng = np.random.default_rng(1)
    seen = [attention(protocol, "Visual", "laptop", Model(visual_identify=0.3), list(pool.names), rng)
            for _ in range(2000)]
    assert abs(seen.count(("laptop",)) / 2000 - 0.3) < 0.04 and all(len(f) == 1 for f in seen)
    assert attention(protocol, "Ask-first", "laptop", Model(), list(pool.names), rng) == ("laptop",)


def test_a_simulated_demonstration_is_the_plain_boltzmann_choice(setting):
    """`choose_demonstration` finds the candidates with array masks; a plain loop over the pool's rows (the
    training trajectories to the target not yet given) with the same random stream picks the same rows."""
    from asqrl.study.simulate import choose_demonstration, training_mask

    protocol, env, pool = setting
    names, targets = list(pool.names), np.asarray(pool.info["target"])
    train, mask = set(pool.indices("train").tolist()), training_mask(pool)
    assert mask.sum() == len(train) and all(mask[r] for r in train)
    model = Model()

    def plain(given, focus, target, rng):
        rows = np.array([r for r in range(len(targets)) if targets[r] == target and r in train and r not in given])
        beta = np.array([model.beta if (n in focus or len(focus) == len(names)) else model.relax * model.beta
                         for n in names])
        logits = pool.phi_all[rows] @ (beta * env.theta_star)
        p = np.exp(logits - logits.max())
        return int(rng.choice(rows, p=p / p.sum()))

    for seed in range(6):
        target = str(protocol.targets[seed % len(protocol.targets)])
        focus = (names[seed % len(names)],) if seed % 3 else tuple(names)
        given: list[int] = []
        fast_rng, plain_rng = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(3):
            row = choose_demonstration(env, pool, names, targets, mask, given, focus, target, model, fast_rng)
            assert row == plain(given, focus, target, plain_rng) and row not in given and mask[row]
            assert targets[row] == target
            given.append(row)
