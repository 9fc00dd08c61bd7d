"""The tables on the terminal fit an 80-column terminal without a cell cut ("…"), the full
tables staying in the files and in wide logs; the comparison with the paper carries the note
on the VOR scale; an agent whose own return fell far below its control's is flagged."""

import io
import json
from pathlib import Path

import pytest
from rich.console import Console

from riskmarl.cli import _print_eval
from riskmarl.experiments.frontier import Frontier, print_frontier
from riskmarl.experiments.report import Report, print_report
from riskmarl.experiments.tables import VOR_SCALE_NOTE, collect_combined, left_the_game

PAPER = Path(__file__).parent.parent / "results" / "paper"


def screen(width: int, show) -> str:
    """What ``show(console)`` prints on a terminal ``width`` columns wide."""
    console = Console(width=width, record=True, file=io.StringIO())
    show(console)
    return console.export_text()


def fits(text: str, width: int = 80) -> bool:
    return max(map(len, text.splitlines())) <= width and "…" not in text


@pytest.fixture(scope="module")
def paper_report() -> Report:
    preset, _, protocol, rows = collect_combined(PAPER)
    return Report(PAPER, protocol, preset, rows, [PAPER / "table1.md"])


def test_report_fits_80_columns_and_keeps_the_full_table_in_a_wide_log(paper_report):
    narrow = screen(80, lambda c: print_report(paper_report, c))
    assert fits(narrow)
    assert "on this screen: means only; the full tables with 95% CIs: " in narrow
    assert "0.017" in narrow and "[0.013, 0.021]" not in narrow  # 1,1's uncon. vor: its mean, its CI in the file
    wide = screen(400, lambda c: print_report(paper_report, c))
    assert "[0.013, 0.021]" in wide and "on this screen" not in wide and "own" in wide  # every column


def test_the_comparison_with_the_paper_says_why_its_vor_is_larger(paper_report):
    text = " ".join(screen(80, lambda c: print_report(paper_report, c)).split())
    assert " ".join(VOR_SCALE_NOTE.split()) in text
    assert "Readings of the paper's VOR scale" in VOR_SCALE_NOTE and "10-70x" in VOR_SCALE_NOTE


def test_an_agent_far_below_its_controls_return_is_flagged(paper_report):
    row = next(r for r in paper_report.rows if r["scenario"] == [1, 1] or tuple(r["scenario"]) == (1, 1)
               if r["method"].startswith("method"))
    adversary, good = row["agents"]
    assert left_the_game(adversary) == pytest.approx((-39.75, -1.78, "control"), abs=0.01)  # issue 40: -1.8 -> -40
    assert left_the_game(good) is None  # -8.06 against -6.90: a cost, not a flight
    text = " ".join(screen(80, lambda c: print_report(paper_report, c)).split())
    assert ("! adversary_0 (1,1 method: actor): own return far below its control's (-39.75 vs -1.78): "
            "it may have left the game") in text
    assert "-39.75!" in text and "-8.06!" not in text


def test_left_the_game_threshold():
    agent = lambda con, ctrl, uncon=(-7.0, -7.5, -6.5): {"con_return": con, "ctrl_return": ctrl,  # noqa: E731
                                                        "uncon_return": uncon}
    assert left_the_game(agent((-4.5, -5, -4), (-2.0, -2.2, -1.8))) == (-4.5, -2.0, "control")  # > 2x as bad
    assert left_the_game(agent((-3.9, -4, -3.8), (-2.0, -2.2, -1.8))) is None  # lower by less than |-2.0|
    assert left_the_game(agent((-0.8, -0.9, -0.7), (-0.1, -0.2, 0.0))) is None  # within FAR_BELOW of 0
    assert left_the_game(agent((-16.0, -20, -12), None)) == (-16.0, -7.0, "MADDPG")  # no control: MADDPG's
    assert left_the_game(agent((-5.0, -6, -4), (-2.0, -10.0, 1.0))) is None  # within the control's wide CI
    assert left_the_game(agent(None, None)) is None


def test_evaluate_table_fits_80_columns():
    summary = json.loads((PAPER / "method" / "2v2" / "rc-maddpg-actor" / "eval.json").read_text())
    narrow = screen(80, lambda c: _print_eval(summary, c))
    assert fits(narrow) and "adversary_1" in narrow and "team good" in narrow
    wide = screen(180, lambda c: _print_eval(summary, c))
    e = summary["mean_ci"]["vor"]["agents"][0]
    assert f"{e['mean']:.3f} [{e['ci95'][0]:.3f}, {e['ci95'][1]:.3f}]" in wide  # a log: one line per row


def test_frontier_table_fits_80_columns(tmp_path):
    verdicts = [{"scenario": "2v2", "mode": "choice", "agent": name, "maddpg_vor": 0.0745, "delta": 0.0375,
                 "lowest_vor": 0.0123, "at_lambda": 100.0, "return_there": -45.67, "maddpg_return": -3.69,
                 "cheapest_under_delta": {"lambda": 30.0, "good_team_cost": 0.123}, "paper_cost": 0.19}
                for name in ("adversary_0", "adversary_1", "agent_0", "agent_1")]
    text = screen(80, lambda c: print_frontier(Frontier(tmp_path, None, [], verdicts, []), c))
    assert fits(text) and "12%@30(19%)" in text
