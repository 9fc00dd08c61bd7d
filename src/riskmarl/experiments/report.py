"""The report of a reproduction, from its saved results alone: Table 1 (:mod:`riskmarl.experiments.tables`)
and the plots (:mod:`riskmarl.experiments.plots`), or a frontier's (:mod:`riskmarl.experiments.frontier`);
and the report of a folder of reproductions, one Table 1 of them all.

Reads what :mod:`riskmarl.experiments.reproduce` saved in ``DIR`` (protocol.json, every stage's
eval.json, delta.json, the jobs' metrics.csv; :mod:`riskmarl.experiments.layout`) and writes::

    table1.md   Table 1 with 95% CIs, our numbers beside the paper's, and notes on what is shown
    table1.csv  the same figures and more, one row per (scenario, constraint mode)
    plots/learning_<NvM>.png   learning curves: team returns, Lambda_hat(s0) against delta, lambda
    plots/reward_vs_vor.png    every seed's good-team reward against its vor
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from riskmarl.experiments.files import write_text
from riskmarl.experiments.frontier import Frontier, write_frontier
from riskmarl.experiments.layout import (
    PLOTS, SCATTER_PLOT, TABLE_CSV, TABLE_MD, learning_plot, read_protocol, reproductions_in,
)
from riskmarl.experiments.plots import plot_learning, plot_scatter
from riskmarl.experiments.protocol import Protocol
from riskmarl.experiments.tables import (
    PER_AGENT_HEADER, TABLE1_HEADER, VOR_SCALE_NOTE, collect, collect_combined, left_the_game, per_agent_cells,
    table1_cells, table1_csv, table1_markdown,
)


@dataclasses.dataclass
class Report:
    """What :func:`write_report` wrote, and the table rows it printed."""

    out: Path
    protocol: Protocol
    preset: str
    rows: list[dict]
    files: list[Path]


def write_report(out: Path) -> Report:
    """Rebuild table1.md, table1.csv and the plots of ``out`` from its saved results."""
    out = Path(out)
    preset, protocol, rows = collect(out)
    delta_from = read_protocol(out)[0].get("delta_from")
    write_text(out / TABLE_MD, table1_markdown(preset, protocol, rows, delta_from=delta_from))
    write_text(out / TABLE_CSV, table1_csv(rows))
    files = [out / TABLE_MD, out / TABLE_CSV]
    for s in protocol.scenarios:
        files.append(plot_learning(out, protocol, s, out / PLOTS / learning_plot(s)))
    files.append(plot_scatter(out, protocol, out / PLOTS / SCATTER_PLOT))
    return Report(out, protocol, preset, rows, files)


def write_combined_report(out: Path) -> Report:
    """Every reproduction's own report in ``out`` (:func:`reproductions_in`), then their rows in
    one table1.md and table1.csv in ``out``."""
    out = Path(out)
    preset, methods, protocol, rows = collect_combined(out)
    files = [f for sub in reproductions_in(out) for f in write_report(sub).files]
    write_text(out / TABLE_MD, table1_markdown(preset, protocol, rows, methods))
    write_text(out / TABLE_CSV, table1_csv(rows))
    return Report(out, protocol, preset, rows, [out / TABLE_MD, out / TABLE_CSV, *files])


LOG_WIDTH = 180  # the width of the tables off a terminal (logs): wide enough for their full form
NAME_WIDTH = 16  # the widest a name column is kept whole (adversary_0, literal: target)


def screen_console(console=None):
    """``console``, else the terminal at its own width, else (logs, pipes) ``LOG_WIDTH`` columns."""
    from rich.console import Console

    if console is not None:
        return console
    console = Console()
    return console if console.is_terminal else Console(width=LOG_WIDTH)


def print_fitted(console, title: str, forms: list[tuple[list[str], list[list[str]], str | None]],
                 left: int) -> None:
    """The first of ``forms`` (``(header, rows, note)``, the fullest first) whose table fits the
    console's width, else the last, folded where it must be but never cut with "…", and its
    note (what it leaves out and where that is) under it; ``left``: the columns aligned left."""
    from rich import box
    from rich.measure import Measurement
    from rich.table import Table
    from rich.text import Text

    def build(header, rows, whole: bool):
        table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False,
                      padding=0)
        for i, h in enumerate(header):  # with ``whole``, a left column (names) keeps its longest word whole
            words = [len(w) for r in rows for w in Text.from_markup(r[i]).plain.split()] if whole and i < left else []
            table.add_column(h, justify="left" if i < left else "right", overflow="fold",
                             min_width=min(max(words, default=0), NAME_WIDTH) or None)
        for row in rows:
            table.add_row(*row)
        return table

    def measure(table):
        return Measurement.get(console, console.options.update_width(10_000), table)

    for header, rows, note in forms:
        table = build(header, rows, whole=True)
        if measure(table).maximum <= console.width:
            break
    else:  # the last form, squeezed: its names whole where the other columns leave room
        if measure(table).minimum > console.width:
            table = build(header, rows, whole=False)
    console.print(table)
    if note:
        console.print(note)


# the per-agent table's headers in its compact forms (its title says what RC and ctrl are)
SHORT = {"RC-MADDPG\nvor": "RC\nvor", "RC-MADDPG\nreturn": "RC\nreturn", "control\nreturn": "ctrl\nreturn",
         "control\nvor": "ctrl\nvor", "satisfied\n(95%)": "within\n(95%)"}


def _without(header: list[str], rows: list[list[str]], note: str | None, drop: tuple[str, ...] = ()):
    """The form ``(header, rows, note)`` less the columns named in ``drop``, its headers
    shortened (``SHORT``)."""
    keep = [i for i, h in enumerate(header) if h not in drop]
    return [SHORT.get(header[i], header[i]) for i in keep], [[r[i] for i in keep] for r in rows], note


def print_report(report: Report, console=None) -> None:
    """Table 1 and the per-agent table on the terminal (rich), each in the fullest form that
    fits its width (an 80-column terminal: means without their CIs, fewer columns; the full
    tables are in table1.md), the note on the VOR scale, the agents whose return fell far below
    their control's (:func:`~riskmarl.experiments.tables.left_the_game`), then where the files are."""
    console = screen_console(console)
    seeds = " or ".join(dict.fromkeys(str(r["seeds"]) for r in report.rows)) or report.protocol.seeds
    ours = [i for i, h in enumerate(TABLE1_HEADER) if h != "paper"]  # each "paper" column goes under ours
    has_paper = [TABLE1_HEADER[i + 1:i + 2] == ["paper"] for i in ours]
    header = [TABLE1_HEADER[i].replace(" ", "\n", 1) for i in ours]

    def table1_rows(sep):
        rows = []
        for r in report.rows:
            cells = table1_cells(r, mark=("[bold]", "[/bold]"), sep=sep)
            rows.append([cells[i] + (f"\n[dim]paper {cells[i + 1]}[/dim]" if p else "")
                         for i, p in zip(ours, has_paper)])
        return rows

    control = ("control\nvor", "control\nreward")
    cut = f"(on this screen: means only; the full tables with 95% CIs: {report.out / TABLE_MD})"
    print_fitted(console, f"Table 1 (preset {report.preset}): ours = mean [95% CI] over {seeds} seeds, paper's below; "
                          "bold = vor <= delta",
                 [(header, table1_rows("\n"), None), (header, table1_rows(None), cut),
                  _without(header, table1_rows(None), cut, control)], left=2)
    console.print("reward = good team's summed undiscounted episode return; vor = per-agent vor summed over "
                  f"the good agents; notes in {report.out / TABLE_MD}")
    console.print(VOR_SCALE_NOTE)
    flagged = []

    def agent_rows(sep):
        rows = []
        for r in report.rows:
            for a in r["agents"]:
                cells = per_agent_cells(r, a, mark=("[bold]", "[/bold]"), sep=sep)
                if left_the_game(a):
                    cells[PER_AGENT_HEADER.index("RC-MADDPG return")] += "!"
                rows.append(cells)
        return rows

    for r in report.rows:
        for a in r["agents"]:
            if (low := left_the_game(a)) is not None:
                flagged.append(f"! {a['agent']} ({r['scenario'][0]},{r['scenario'][1]} {r['method']}): own return "
                               f"far below its {low[2]}'s ({low[0]:.2f} vs {low[1]:.2f}): it may have left the game")
    header = [h.replace(" ", "\n", 1) for h in PER_AGENT_HEADER]
    full = (header, agent_rows("\n"), None)
    means = _without(header, agent_rows(None), cut, ("own\nfrontier",))
    print_fitted(console, "Every agent (the adversaries are constrained too): mean [95% CI]; bold = vor <= delta; "
                          "RC = RC-MADDPG, ctrl = its control (lambda held at 0)",
                 [full, means, _without(*means, ("ctrl\nvor",))], left=3)
    for line in flagged:
        console.print(line)
    for f in report.files:
        console.print(f"wrote {f}")


def write_results(out: Path) -> Report | Frontier:
    """A reproduction's Table 1 report, or a frontier's (``Protocol.frontier``), from its files."""
    return write_frontier(out) if read_protocol(out)[1].frontier else write_report(out)
