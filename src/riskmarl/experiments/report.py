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
    PER_AGENT_HEADER, TABLE1_HEADER, collect, collect_combined, per_agent_cells, table1_cells, table1_csv,
    table1_markdown,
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


def print_report(report: Report, console=None) -> None:
    """Table 1 on the terminal (rich), then where the files are."""
    from rich.console import Console
    from rich.table import Table

    if console is None:
        console = Console()
        if not console.is_terminal:  # logs: wide enough that the CIs are not folded
            console = Console(width=160)
    seeds = " or ".join(dict.fromkeys(str(r["seeds"]) for r in report.rows)) or report.protocol.seeds
    table = Table(title=f"Table 1 (preset {report.preset}): ours = mean [95% CI] over {seeds} seeds, "
                        "paper's below; bold = vor <= delta", title_justify="left")
    ours = [i for i, h in enumerate(TABLE1_HEADER) if h != "paper"]  # each "paper" column goes under ours
    has_paper = [TABLE1_HEADER[i + 1:i + 2] == ["paper"] for i in ours]
    for i in ours:
        table.add_column(TABLE1_HEADER[i], justify="left" if i < 2 else "right")
    for r in report.rows:
        cells = table1_cells(r, mark=("[bold]", "[/bold]"), sep="\n")
        table.add_row(*(cells[i] + (f"\n[dim]paper {cells[i + 1]}[/dim]" if p else "")
                        for i, p in zip(ours, has_paper)))
    console.print(table)
    console.print("reward = good team's summed undiscounted episode return; vor = per-agent vor summed over "
                  f"the good agents; notes in {report.out / TABLE_MD}")
    agents = Table(title="Every agent (the adversaries are constrained too): mean [95% CI]; bold = vor <= delta",
                   title_justify="left")
    for i, h in enumerate(PER_AGENT_HEADER):
        agents.add_column(h, justify="left" if i < 3 else "right")
    for r in report.rows:
        for a in r["agents"]:
            agents.add_row(*per_agent_cells(r, a, mark=("[bold]", "[/bold]"), sep="\n"))
    console.print(agents)
    for f in report.files:
        console.print(f"wrote {f}")


def write_results(out: Path) -> Report | Frontier:
    """A reproduction's Table 1 report, or a frontier's (``Protocol.frontier``), from its files."""
    return write_frontier(out) if read_protocol(out)[1].frontier else write_report(out)
