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
    assert wide.startswith("[train]  episode 10/100  ━") and wide.endswith("return adv +1.00")
    assert wide.split("  ")[2] == "━" * 10 + "─" * 10  # the bar: half done, BAR_WIDTH columns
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
        assert "ETA …" in p.line(80)  # no steady rate yet: no guess from the warm-up's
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


def test_the_bar_keeps_its_width_and_the_returns_are_shortened_instead(clock):
    """At 80 columns the bar neither appears nor disappears with the length of the returns."""
    p = Progress("train", total=1000, quiet=True)
    with p:
        p._live = object()  # as on a terminal: the line has a bar
        bars = set()
        for k in (1, 2, 4, 8):
            clock.t += 10
            p.update(100 * k, {f"agent_{i}": -123.45 * i for i in range(k)})
            line = p.line(80)
            assert len(line) <= 80
            bars.add(line.split("  ")[2])
            assert "ETA" in line
        p._live = None
    assert len(bars) == 4 and {len(b) for b in bars} == {pg.BAR_WIDTH}  # a bar in every line, one width
    assert line.endswith("…")  # eight agents' returns: cut, not the bar


def test_a_phase_line_moves_in_a_log(clock, capsys):
    """Not a terminal: a long phase prints its line again every line_seconds, its clock moving."""
    import time

    with Progress("train", line_seconds=0.05) as p:
        with p.phase("compiling the training program"):
            for _ in range(3):
                clock.t += 20
                time.sleep(0.2)  # real time: the ticker prints meanwhile
    lines = [line for line in capsys.readouterr().err.splitlines() if "compiling" in line]
    assert lines[0] == "[train]  compiling the training program ...  0:00"
    assert {"0:20", "0:40", "1:00"} <= {line.rsplit("  ", 1)[1] for line in lines}  # the clock moved
    assert all(len(line) <= 80 for line in lines)
