"""The plots are fit for a paper: no absolute path in a title, no tick labels on top of each
other, no title cut at the figure's edge, the legend off the data, and curves that coincide
still told apart. Drawn from the kept results in results/paper (no training)."""

from pathlib import Path

import pytest

from riskmarl.experiments import plots
from riskmarl.experiments.layout import read_protocol

PAPER = Path(__file__).parent.parent / "results" / "paper"


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions make, drawn, instead of written."""
    figures = []

    def keep(fig, path):
        fig.canvas.draw()
        figures.append(fig)
        return path

    monkeypatch.setattr(plots, "save_figure", keep)
    return figures


def _boxes(texts, renderer):
    return [t.get_window_extent(renderer) for t in texts if t.get_visible() and t.get_text()]


def check_publishable(fig) -> None:
    renderer = fig.canvas.get_renderer()
    whole = fig.bbox
    for ax in fig.axes:
        if not ax.axison:
            continue
        assert ax.get_legend() is None, "a legend inside a panel sits on its data"
        for axis in (ax.xaxis, ax.yaxis):
            boxes = _boxes(axis.get_ticklabels(), renderer)
            for i, a in enumerate(boxes):
                assert not any(a.overlaps(b) for b in boxes[i + 1:]), [t.get_text() for t in axis.get_ticklabels()]
        title = ax.title.get_window_extent(renderer)
        assert whole.x0 <= title.x0 and title.x1 <= whole.x1, f"clipped title: {ax.get_title()}"
    assert fig.legends, "one legend for the figure"
    legend = fig.legends[0].get_window_extent(renderer)
    assert not any(legend.overlaps(ax.get_window_extent(renderer)) for ax in fig.axes if ax.axison)
    assert "/" not in fig._suptitle.get_text().split(":")[0]  # no path in the title


def test_learning_curves_with_symlog_panels_are_publishable(drawn):
    out = PAPER / "literal"
    protocol = read_protocol(out)[1]
    plots.plot_learning(out, protocol, (1, 2), Path("unused.png"))
    check_publishable(drawn[0])


def test_curves_that_coincide_are_told_apart(drawn):
    """In learning_1v1 MADDPG, RC-MADDPG and its control lie on top of each other (good team)."""
    out = PAPER / "method"
    plots.plot_learning(out, read_protocol(out)[1], (1, 1), Path("unused.png"))
    fig = drawn[0]
    check_publishable(fig)
    lines = [ln for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
    styles = {(ln.get_color(), ln.get_linestyle(), ln.get_marker()) for ln in lines}
    assert len(lines) == 3 and len({s[1:] for s in styles}) == 3  # each its own line style and marker


def test_a_runs_learning_curves_name_no_absolute_path(drawn, monkeypatch, tmp_path):
    job = PAPER / "method" / "1v1" / "rc-maddpg-actor" / "seeds_0-9"
    monkeypatch.chdir(tmp_path)
    plots.plot_run(job.resolve())
    title = drawn[0]._suptitle.get_text()
    assert title.startswith("seeds_0-9: RC-MADDPG") and str(PAPER) not in title
    check_publishable(drawn[0])


def test_scatter_and_frontier_are_publishable(drawn):
    out = PAPER / "method"
    plots.plot_scatter(out, read_protocol(out)[1], Path("unused.png"))
    points = [{"scenario": "1v1", "mode": "choice", "agent": a, "lambda": lam, "vor": (v, 0.8 * v, 1.2 * v),
               "return": (r, r - 1, r + 1), "delta": 0.01, "seeds": 3}
              for a in ("adversary_0", "agent_0") for lam, v, r in ((None, 0.02, -2.0), (0.0, 0.02, -2.1),
                                                                     (10.0, 0.008, -6.0), (100.0, 0.004, -30.0))]
    plots.plot_frontier(points, "Keep-Away", "1v1", "choice", Path("unused.png"))
    for fig in drawn:
        check_publishable(fig)


def test_every_method_has_its_colours():
    """Each method of ``train --method`` (and its control) has a style in the plots."""
    from riskmarl.algos.config import choices
    from riskmarl.experiments.plots import stage_style

    for method in choices("method"):
        assert stage_style(f"rc-maddpg-{method}")[0] == f"RC-MADDPG {method}"
        assert stage_style(f"rc-maddpg-{method}-lambda0")[0].startswith("control")
