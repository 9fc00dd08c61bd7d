"""The progress line: it fits its width, drops the least important fields first, says when it
is compiling, and takes its ETA from the rate of the work alone."""

import types

import pytest

from riskmarl.experiments import progress as pg
from riskmarl.experiments.progress import BAR, Progress, fit


@pytest.fixture
def clock(monkeypatch):
    """A clock the test moves by hand."""
    now = types.SimpleNamespace(t=1000.0)
    monkeypatch.setattr(pg, "time", types.SimpleNamespace(monotonic=lambda: now.t))
    return now


def test_fit_drops_the_least_important_fields_first():
    fields = [(2, "[train]"), (0, "episode 10/100"), (4, BAR), (1, "ETA 1:00"), (3, "return adv +1.00")]
    wide = fit(fields, 80, done=0.5)
    assert len(wide) == 80 and wide.startswith("[train]  episode 10/100  ━") and wide.endswith("return adv +1.00")
    assert wide.split("  ")[2] == "━" * 14 + "─" * 13  # the bar: half done, over the width the others leave
    assert fit(fields, 51) == "[train]  episode 10/100  ETA 1:00  return adv +1.00"  # the bar went first
    assert fit(fields, 34) == "[train]  episode 10/100  ETA 1:00"
    assert fit(fields, 24) == "episode 10/100  ETA 1:00"
    assert fit(fields, 10) == "episode 10"  # what is left is cut, never wrapped


def test_eta_comes_from_the_work_after_compiling(clock):
    p = Progress("train", total=1000, seeds=2, episode_steps=25, quiet=True)
    with p:
        with p.phase("compiling the training program"):
            clock.t += 30
            assert p.line(80) == "[train]  compiling the training program ...  0:30"
        clock.t += 10
        p.update(100, {"adv": -1.5, "good": -6.25})  # 100 episodes in 10 s of work
        line = p.line(80)
        assert line == "[train]  episode 100/1,000  ETA 1:30  return adv -1.50 good -6.25"  # not 6:00 with the 30 s
        assert p.line(200).endswith("250 frames/s x 2 seeds  0:40 elapsed")
        assert p.line(40) == "[train]  episode 100/1,000  ETA 1:30"
        with p.phase("compiling the training program"):  # a shorter last chunk: its compile is left out too
            clock.t += 60
        clock.t += 5
        p.update(150)
        assert "ETA 1:25" in p.line(80)  # 850 episodes at 150 / 15 s


def test_eta_leaves_a_faster_warm_up_out(clock):
    p = Progress("train", total=1000, quiet=True)
    with p:
        clock.t += 1
        p.update(200, steady=False)  # warm-up: collecting only
        assert "ETA 0:04" in p.line(80)  # all it knows
        clock.t += 10
        p.update(300)  # updating: 100 episodes in 10 s
        assert "ETA 1:10" in p.line(80)  # 700 episodes at 10/s


def test_plain_lines_for_logs(clock, capsys):
    """Not a terminal: a line when a phase begins and at most every line_seconds while counting."""
    with Progress("evaluate") as p:
        with p.phase("1,000 episodes per seed (2/3)"):
            pass
    with Progress("train", total=300, line_seconds=10) as p:
        for episode in (100, 200, 300):
            clock.t += 4
            p.update(episode)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "[evaluate]  1,000 episodes per seed (2/3) ...  0:00"
    assert [line.split("  ")[1] for line in lines[1:]] == ["episode 100/300", "episode 300/300"]  # 200 was too soon
