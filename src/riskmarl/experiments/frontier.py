"""The reward-risk frontier of a reproduction made with held multipliers (``riskmarl frontier``).

A frontier is a reproduction (:mod:`riskmarl.experiments.reproduce`) whose RC-MADDPG stages
hold the multiplier fixed, one stage per value (``Protocol.frontier``), for every agent
alike. For each agent it answers how low a vor our policies reach and at what cost in
return, so that a bound delta_i (half of MADDPG's vor) can be judged reachable or not: the
supplement's Slater assumption, measured. Writes into ``DIR``::

    frontier.md, frontier.csv, frontier.json   every (scenario, mode, lambda, agent) point
    plots/frontier_<NvM>_<mode>.png              per agent: return against vor, 95% CIs over
                                                 seeds, MADDPG's point and delta_i marked
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import numpy as np

from riskmarl.errors import UsageError
from riskmarl.experiments.files import write_text
from riskmarl.experiments.layout import (
    FRONTIER_CSV, FRONTIER_JSON, FRONTIER_MD, PLOTS, Stage, frontier_plot, paper_reward_cost, read_delta,
    read_protocol, read_reachability, read_summary, scenario_name, write_reachability,
)
from riskmarl.experiments.plots import plot_frontier
from riskmarl.experiments.protocol import Protocol
from riskmarl.experiments.stats import bootstrap_ci
from riskmarl.experiments.tables import ci_text, md_table, task_title


@dataclasses.dataclass
class Frontier:
    """What :func:`write_frontier` wrote: its points and, per agent, the verdict."""

    out: Path
    protocol: Protocol
    points: list[dict]
    verdicts: list[dict]
    files: list[Path]


def _agent_point(summary: dict, i: int, n_adversaries: int) -> dict:
    """vor and return (mean, lo, hi over seeds) of agent i, the good team's summed return, and
    the seeds' vor <= delta counts."""
    def ci(per_seed):
        return [float(v) for v in bootstrap_ci(np.asarray(per_seed, np.float64))]

    per_seed = {k: np.asarray(summary["per_seed"][k], np.float64) for k in ("vor", "return_mean")}
    point = {"vor": ci(per_seed["vor"][:, i]), "return": ci(per_seed["return_mean"][:, i]),
             "good_team_return": ci(per_seed["return_mean"][:, n_adversaries:].sum(1)),
             "seeds": len(summary["seeds"])}
    if "satisfied" in summary:
        point["satisfied"] = int(np.asarray(summary["satisfied"], bool)[:, i].sum())
        point["satisfied_95"] = int(np.asarray(summary["satisfied_95"], bool)[:, i].sum())
    return point


def collect_points(out: Path, protocol: Protocol) -> list[dict]:
    """One dict per (scenario, mode, multiplier, agent); MADDPG's points have ``lambda`` None."""
    points = []
    for s in protocol.scenarios:
        scn = out / scenario_name(s)
        delta = read_delta(scn)
        for mode in protocol.modes:
            for stage in [Stage("maddpg")] + [Stage("rc-maddpg", mode, lam) for lam in protocol.frontier]:
                summary = read_summary(scn / stage.name)
                if summary is None:
                    continue
                for i, agent in enumerate(summary["agents"]):
                    points.append({"scenario": scenario_name(s), "mode": mode, "lambda": stage.held, "agent": agent,
                                   "delta": None if delta is None else float(delta[i]),
                                   **_agent_point(summary, i, s[0])})
    return points


def good_team_cost(base: dict, point: dict) -> float:
    """The relative cost in the good team's return of a point against MADDPG's, the paper's
    reading of its reward column: (R_MADDPG - R) / |R_MADDPG|."""
    r0 = base["good_team_return"][0]
    return (r0 - point["good_team_return"][0]) / abs(r0)


def verdicts(points: list[dict], paper_costs: dict[str, float | None] | None = None) -> list[dict]:
    """Per (scenario, mode, agent): the lowest mean vor of the held multipliers, its lambda and
    return cost against MADDPG, whether it reaches delta (mean vor <= delta), and of the points
    that reach it the one with the least good-team cost, against the paper's cost for the
    scenario (``paper_costs``, by scenario name) where there is one."""
    paper_costs = paper_costs or {}
    out = []
    keys = dict.fromkeys((p["scenario"], p["mode"], p["agent"]) for p in points)
    for scenario, mode, agent in keys:
        mine = [p for p in points if (p["scenario"], p["mode"], p["agent"]) == (scenario, mode, agent)]
        base = next((p for p in mine if p["lambda"] is None), None)
        held = [p for p in mine if p["lambda"] is not None]
        if base is None or not held:
            continue
        best = min(held, key=lambda p: p["vor"][0])
        delta = base["delta"]
        under = [p for p in held if delta is not None and p["vor"][0] <= delta]
        cheapest = min(under, key=lambda p: good_team_cost(base, p)) if under else None
        cost = None if cheapest is None else good_team_cost(base, cheapest)
        paper = paper_costs.get(scenario)
        out.append({"scenario": scenario, "mode": mode, "agent": agent, "delta": delta,
                    "maddpg_vor": base["vor"][0], "maddpg_return": base["return"][0],
                    "lowest_vor": best["vor"][0], "lowest_vor_ci": best["vor"][1:], "at_lambda": best["lambda"],
                    "return_there": best["return"][0], "return_cost": base["return"][0] - best["return"][0],
                    "reachable": None if delta is None else bool(best["vor"][0] <= delta),
                    "cheapest_under_delta": None if cheapest is None else {
                        "lambda": cheapest["lambda"], "vor": cheapest["vor"][0], "good_team_cost": cost},
                    "paper_cost": paper,
                    "within_paper_cost": None if paper is None or delta is None else bool(cost is not None and cost <= paper)})
    return out


HELD_FOR = {"all": "for every agent", "adversaries": "for the adversaries (the good agents' at 0)",
            "good": "for the good agents (the adversaries' at 0)"}


def frontier_markdown(protocol: Protocol, points: list[dict], found: list[dict]) -> str:
    lines = [
        "# The reward-risk frontier",
        "",
        f"RC-MADDPG with its multiplier held fixed at each lambda in {list(protocol.frontier)} "
        f"{HELD_FOR[protocol.held_for]}; "
        f"{protocol.seeds} seeds x {protocol.episodes} episodes per point, first seed {protocol.seed}; evaluation "
        f"S={protocol.eval_start_states} start states x K={protocol.eval_rollouts} rollouts. Mean over seeds "
        "[95% bootstrap CI]; returns are undiscounted episode returns; delta_i = half of MADDPG's mean vor_i; "
        "'<= delta' counts the seeds under it (at 95% confidence in brackets).",
        "",
    ]
    header = ["N,M", "mode", "agent", "lambda", "vor", "delta", "<= delta", "return"]
    rows = [[p["scenario"], p["mode"], p["agent"], "MADDPG" if p["lambda"] is None else f"{p['lambda']:g}",
             ci_text(p["vor"], 4), "n/a" if p["delta"] is None else f"{p['delta']:.4f}",
             f"{p['satisfied']}/{p['seeds']} ({p['satisfied_95']}/{p['seeds']})" if "satisfied" in p else "",
             ci_text(p["return"], 2)] for p in points]
    lines += [md_table(header, rows, right_from=3), "", "Per agent, the lowest vor on the frontier:", ""]
    for v in found:
        reach = "n/a" if v["reachable"] is None else ("reachable" if v["reachable"] else "NOT reached")
        lines.append(f"- {v['scenario']} {v['mode']} {v['agent']}: lowest vor {v['lowest_vor']:.4f} at lambda = "
                     f"{v['at_lambda']:g} (MADDPG {v['maddpg_vor']:.4f}, delta {v['delta']:.4f}: {reach}), "
                     f"return {v['return_there']:.2f} against MADDPG's {v['maddpg_return']:.2f}; "
                     f"{cheapest_text(v)}")
    return "\n".join(lines) + "\n"


def cheapest_text(v: dict) -> str:
    """Where an agent's frontier meets its bound at the least cost to the good team, and
    whether that is within the paper's cost."""
    c = v["cheapest_under_delta"]
    if c is None:
        return "no point under delta"
    text = f"under delta at the least good-team cost: lambda = {c['lambda']:g}, cost {100 * c['good_team_cost']:.1f}%"
    if v["paper_cost"] is not None:
        text += f" ({'within' if v['within_paper_cost'] else 'beyond'} the paper's {100 * v['paper_cost']:.1f}%)"
    return text


def frontier_csv(points: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["scenario", "mode", "lambda", "agent", "vor", "vor_ci_lo", "vor_ci_hi", "return", "return_ci_lo",
                "return_ci_hi", "delta", "seeds", "seeds_satisfied", "seeds_satisfied_95"])
    for p in points:
        w.writerow([p["scenario"], p["mode"], "" if p["lambda"] is None else p["lambda"], p["agent"], *p["vor"],
                    *p["return"], "" if p["delta"] is None else p["delta"], p["seeds"], p.get("satisfied", ""),
                    p.get("satisfied_95", "")])
    return buf.getvalue()


def points_and_verdicts(out: Path, protocol: Protocol) -> tuple[list[dict], list[dict]]:
    """A frontier's points and verdicts, from its saved evaluations."""
    points = collect_points(out, protocol)
    return points, verdicts(points, {scenario_name(s): paper_reward_cost(protocol, s) for s in protocol.scenarios})


def write_frontier(out: Path) -> Frontier:
    """Rebuild frontier.md, frontier.csv, frontier.json and the plots of ``out`` from its results."""
    out = Path(out)
    protocol = read_protocol(out)[1]
    points, found = points_and_verdicts(out, protocol)
    write_text(out / FRONTIER_MD, frontier_markdown(protocol, points, found))
    write_text(out / FRONTIER_CSV, frontier_csv(points))
    write_text(out / FRONTIER_JSON, json.dumps({"points": points, "verdicts": found}, indent=1))
    files = [out / FRONTIER_MD, out / FRONTIER_CSV, out / FRONTIER_JSON]
    for s in protocol.scenarios:
        for mode in protocol.modes:
            plot = out / PLOTS / frontier_plot(s, mode)
            files.append(plot_frontier(points, task_title(protocol), scenario_name(s), mode, plot))
    return Frontier(out, protocol, points, found, files)


def _cost_cell(v: dict) -> str:
    c = v["cheapest_under_delta"]
    cost = "none" if c is None else f"{100 * c['good_team_cost']:.0f}%@{c['lambda']:g}"
    return cost + ("" if v["paper_cost"] is None else f"({100 * v['paper_cost']:.0f}%)")


def attach_frontiers(out: Path, frontiers: list[Path]) -> Path:
    """Record in ``out`` (a reproduction) the verdicts of each frontier, for its Table 1's
    "own frontier" column; a frontier attached again replaces its earlier record. Raises
    UsageError, writing nothing, unless each is a frontier of ``out``'s task."""
    task = read_protocol(out)[1].task
    records = []
    for f in frontiers:
        f = Path(f)
        if not (f / FRONTIER_JSON).is_file():
            raise UsageError(f"--frontier {f}: not a frontier (no {FRONTIER_JSON}; riskmarl frontier writes one)")
        protocol = read_protocol(f)[1]
        if protocol.task != task:
            raise UsageError(f"--frontier {f}: a frontier of {protocol.task}, the reproduction is of {task}")
        points, found = points_and_verdicts(f, protocol)
        agents = list(dict.fromkeys(p["agent"] for p in points))
        records.append({"path": str(f.resolve()), "held_for": protocol.held_for, "agents": agents, "verdicts": found})
    given = {r["path"] for r in records}
    return write_reachability(out, [r for r in read_reachability(out) if r["path"] not in given] + records)


def print_frontier(frontier: Frontier, console=None) -> None:
    """The verdict per agent on the terminal (80 columns), then where the files are."""
    from rich import box
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    for (scenario, mode) in dict.fromkeys((v["scenario"], v["mode"]) for v in frontier.verdicts):
        table = Table(title=f"Reward-risk frontier per agent, {scenario}, {mode} mode (held multipliers)",
                      title_justify="left", box=box.SIMPLE, pad_edge=False, caption_justify="left",
                      caption="lowest: the lowest vor @ its lambda; least cost: of the points under delta, the "
                              "least relative cost in the good team's return @ its lambda (the paper's cost)")
        for h in ("agent", "MADDPG\nvor", "delta", "lowest\nvor", "return\nthere", "MADDPG\nreturn",
                  "least cost\n(paper's)"):
            table.add_column(h, justify="left" if h == "agent" else "right", no_wrap=True)
        for v in frontier.verdicts:
            if (v["scenario"], v["mode"]) == (scenario, mode):
                table.add_row(v["agent"], f"{v['maddpg_vor']:.3g}", f"{v['delta']:.3g}",
                              f"{v['lowest_vor']:.3g}@{v['at_lambda']:g}", f"{v['return_there']:.1f}",
                              f"{v['maddpg_return']:.1f}", _cost_cell(v))
        console.print(table)
    for f in frontier.files:
        console.print(f"wrote {f}")
