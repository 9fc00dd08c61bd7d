"""riskmarl frontier on the tiny preset: held multipliers, one stage per lambda, the report."""

import csv
import json

import numpy as np
import pytest

from riskmarl.cli import main
from riskmarl.experiments.frontier import verdicts

FRONTIER = ["frontier", "--preset", "tiny", "--lambdas", "30", "--quiet"]
pytestmark = pytest.mark.xdist_group("frontier")  # one worker: the module's tests share one frontier


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """One tiny frontier, compiled with XLA's expensive optimisations off (as test_reproduce's runs)."""
    import jax

    out = tmp_path_factory.mktemp("frontier") / "f"
    jax.config.update("jax_disable_most_optimizations", True)
    try:
        assert main([*FRONTIER, "--out", str(out)]) == 0
    finally:
        jax.config.update("jax_disable_most_optimizations", False)
    return out


def test_each_lambda_is_held_and_reported(made):
    out = made
    for lam in (30,):
        with (out / "1v1" / f"rc-maddpg-target-lambda{lam}" / "seeds_0-1" / "metrics.csv").open() as f:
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
    assert data["verdicts"] == verdicts(points) and len(data["verdicts"]) == 2
    for v in data["verdicts"]:
        held = [p for p in points if p["agent"] == v["agent"] and p["lambda"] is not None]
        assert v["lowest_vor"] == min(p["vor"][0] for p in held)
        assert v["reachable"] == (v["lowest_vor"] <= v["delta"])
    assert (out / "plots" / "frontier_1v1_target.png").stat().st_size > 10_000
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


def test_verdict_says_unreachable_when_no_point_is_under_delta():
    pts = [{"scenario": "1v1", "mode": "actor", "agent": "a", "lambda": lam, "delta": 0.1, "vor": [v, v, v],
            "return": [r, r, r], "seeds": 3} for lam, v, r in ((None, 0.2, -1.0), (1.0, 0.15, -2.0), (10.0, 0.12, -4.0))]
    (v,) = verdicts(pts)
    assert (v["lowest_vor"], v["at_lambda"], v["reachable"]) == (0.12, 10.0, False)
    assert np.isclose(v["return_cost"], 3.0)
