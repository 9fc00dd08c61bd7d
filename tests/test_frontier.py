"""riskmarl frontier on the tiny preset: held multipliers, one stage per lambda, the report."""

import csv
import json

import numpy as np
import pytest

from riskmarl.cli import main
from riskmarl.experiments.frontier import verdicts
from riskmarl.experiments.layout import REACHABILITY_JSON
from riskmarl.experiments.tables import frontier_text, own_frontier_verdicts

FRONTIER = ["frontier", "--preset", "tiny", "--lambdas", "30", "--quiet"]
pytestmark = pytest.mark.xdist_group("frontier")  # one worker: the module's tests share one frontier


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """One tiny frontier (compiled with XLA's expensive optimisations off, as every test's: conftest)."""
    out = tmp_path_factory.mktemp("frontier") / "f"
    assert main([*FRONTIER, "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_each_lambda_is_held_and_reported(made):
    out = made
    for lam in (30,):
        with (out / "1v1" / f"rc-maddpg-literal-lambda{lam}" / "seeds_0-1" / "metrics.csv").open() as f:
            held = {float(r["lambda"]) for r in csv.DictReader(f)}
        assert held == {float(lam)}, f"lambda {lam} was not held: {held}"
    data = json.loads((out / "frontier.json").read_text())
    points = data["points"]
    assert {(p["agent"], p["lambda"]) for p in points} == {
        (a, lam) for a in ("adversary_0", "agent_0") for lam in (None, 30.0)}
    delta = json.loads((out / "1v1" / "delta.json").read_text())["delta"]
    for p in points:
        assert p["delta"] == delta[0 if p["agent"] == "adversary_0" else 1]
        assert p["vor"][1] <= p["vor"][0] <= p["vor"][2] and p["return"][1] <= p["return"][0] <= p["return"][2]
    for p in points:  # one good agent: its return is the good team's
        mine = next(q for q in points if q["agent"] == "agent_0" and q["lambda"] == p["lambda"])
        assert p["good_team_return"] == mine["return"]
    assert data["verdicts"] == verdicts(points, {"1v1": (11.036 - 9.293) / 9.293}) and len(data["verdicts"]) == 2
    for v in data["verdicts"]:
        held = [p for p in points if p["agent"] == v["agent"] and p["lambda"] is not None]
        assert v["lowest_vor"] == min(p["vor"][0] for p in held)
        assert v["reachable"] == (v["lowest_vor"] <= v["delta"])
    assert (out / "plots" / "frontier_1v1_literal.png").stat().st_size > 10_000
    with (out / "frontier.csv").open() as f:
        assert len(list(csv.DictReader(f))) == len(points)


def test_report_rebuilds_it_and_bad_lambdas_exit_2(made, tmp_path, capsys):
    before = (made / "frontier.md").read_text()
    assert main(["report", str(made)]) == 0
    assert (made / "frontier.md").read_text() == before and "lowest vor" in before
    for bad in (["-1"], ["3", "3"]):
        assert main([*FRONTIER[:3], "--lambdas", *bad, "--out", str(tmp_path / "x")]) == 2
        assert "--lambdas must be distinct values >= 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def _points(rows, delta=0.1):
    return [{"scenario": "1v1", "mode": "actor", "agent": "a", "lambda": lam, "delta": delta, "vor": [v, v, v],
             "return": [r, r, r], "good_team_return": [g, g, g], "seeds": 3} for lam, v, r, g in rows]


def test_verdict_says_unreachable_when_no_point_is_under_delta():
    (v,) = verdicts(_points([(None, 0.2, -1.0, -8.0), (1.0, 0.15, -2.0, -8.0), (10.0, 0.12, -4.0, -9.0)]),
                    {"1v1": 0.188})
    assert (v["lowest_vor"], v["at_lambda"], v["reachable"]) == (0.12, 10.0, False)
    assert np.isclose(v["return_cost"], 3.0)
    assert v["cheapest_under_delta"] is None and v["within_paper_cost"] is False


def test_the_least_good_team_cost_under_delta_against_the_papers():
    """Of the points under delta the one that costs the good team least, not the lowest vor."""
    rows = [(None, 0.2, -1.0, -10.0), (3.0, 0.15, -1.0, -10.5), (10.0, 0.09, -2.0, -11.0), (30.0, 0.01, -9.0, -20.0)]
    (v,) = verdicts(_points(rows), {"1v1": 0.188})
    assert v["at_lambda"] == 30.0 and v["cheapest_under_delta"]["lambda"] == 10.0
    assert np.isclose(v["cheapest_under_delta"]["good_team_cost"], 0.1) and v["within_paper_cost"] is True
    (v,) = verdicts(_points(rows), {"1v1": 0.05})
    assert v["within_paper_cost"] is False
    (v,) = verdicts(_points(rows))  # no paper row (another task): no verdict against it
    assert v["paper_cost"] is None and v["within_paper_cost"] is None


def test_a_frontier_attached_to_a_reproduction_says_per_agent_whether_its_bound_is_reachable(made, tmp_path, capsys):
    """riskmarl report OUT --frontier F records F's verdicts in OUT; each agent takes the verdict
    of its own team's frontier over one held for every agent. Bad frontiers exit 2, writing nothing."""
    from riskmarl.experiments.frontier import attach_frontiers

    repro = tmp_path / "repro"  # a reproduction's protocol.json: the frontier's settings without the frontier
    repro.mkdir()
    record = json.loads((made / "protocol.json").read_text())
    record["settings"]["frontier"] = []
    (repro / "protocol.json").write_text(json.dumps(record))
    good = tmp_path / "good"  # the same frontier, as if held for the good team alone
    good.mkdir()
    for name in ("frontier.json", "1v1"):
        (good / name).symlink_to(made / name)
    record["settings"] |= {"frontier": [30.0], "held_for": "good"}
    (good / "protocol.json").write_text(json.dumps(record))

    attach_frontiers(repro, [made, good])
    attach_frontiers(repro, [good])  # again: replaces its record
    frontiers = json.loads((repro / REACHABILITY_JSON).read_text())["frontiers"]
    assert [f["held_for"] for f in frontiers] == ["all", "good"]
    found = own_frontier_verdicts(repro, (1, 1), "literal")
    assert (found["adversary_0"]["held_for"], found["agent_0"]["held_for"]) == ("all", "good")
    want = {v["agent"]: v for v in json.loads((made / "frontier.json").read_text())["verdicts"]}
    for agent, v in found.items():
        assert v["lowest_vor"] == want[agent]["lowest_vor"] and v["delta"] == want[agent]["delta"]
        text = frontier_text(v)
        assert text.startswith("reached at lambda 30" if v["reachable"] else "out of reach: lowest"), text
    assert own_frontier_verdicts(repro, (1, 1), "choice") == {}  # another mode's frontier says nothing

    before = (repro / REACHABILITY_JSON).read_text()
    for bad, message in ((tmp_path / "nothing", "not a frontier"), (repro, "not a frontier")):
        assert main(["report", str(repro), "--frontier", str(bad)]) == 2
        assert message in capsys.readouterr().err
    assert main(["report", str(made), "--frontier", str(good)]) == 2
    assert "attaches frontiers to a reproduction" in capsys.readouterr().err
    assert (repro / REACHABILITY_JSON).read_text() == before


def test_frontier_text_names_the_cost_against_the_papers():
    v = {"held_for": "good", "lowest_vor": 0.002, "delta": 0.004, "paper_cost": 0.188,
         "cheapest_under_delta": {"lambda": 30.0, "vor": 0.003, "good_team_cost": 0.5}}
    assert frontier_text(v) == "reached at lambda 30, good-team cost 50.0%, paper 18.8% (good held)"
    v |= {"cheapest_under_delta": None, "lowest_vor": 0.009}
    assert frontier_text(v) == "out of reach: lowest 0.0090 > delta 0.0040 (good held)"
    assert frontier_text(None) == "n/a"


@pytest.mark.parametrize("methods, lambdas", [([], (0.0, 1.0, 3.0, 10.0, 30.0, 100.0)),
                                              (["--methods", "noise"], (0.0, 0.25, 0.5, 1.0, 2.0, 4.0))])
def test_the_default_lambdas_follow_the_method(methods, lambdas, tmp_path, monkeypatch):
    """Without --lambdas a frontier holds the method's own values: noise's lambda is the log of its
    inverse noise scale, where 10 and more are all but deterministic."""
    from riskmarl.experiments import reproduce

    seen = {}
    monkeypatch.setattr(reproduce, "reproduce", lambda out, preset, overrides, **kw: seen.update(overrides))
    monkeypatch.setattr("riskmarl.cli._print_results", lambda results: None)
    assert main(["frontier", "--preset", "tiny", *methods, "--quiet", "--out", str(tmp_path / "f")]) == 0
    assert seen["frontier"] == lambdas
