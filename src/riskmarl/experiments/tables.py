"""Table 1 of a reproduction as data and as text: its rows from the saved results
(:func:`collect`; :func:`collect_combined` for a folder of reproductions), and table1.md,
table1.csv and the cells the terminal table prints.

What the table shows (docs/algorithm.md, "Metrics" and "Protocol"): "reward" is the good team's summed
undiscounted episode return (``return_mean`` of team ``good``), the reading under which
the paper's Reward scales with M. "vor" is the per-agent ``vor`` summed over the
good agents (for 1v1: the good agent's): the paper's VOR also scales with M, and its
VOR-delta column is exactly half its VOR column, as a sum of per-agent deltas is. A
constrained entry is bold when every good agent's mean vor is <= its delta (
``satisfied``), as the paper bolds VOR <= delta. Runs that are not finished show n/a.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from pathlib import Path

import numpy as np

from riskmarl import envs
from riskmarl.errors import UsageError
from riskmarl.experiments.layout import (
    PLOTS, PROTOCOL_JSON, TABLE_MD, Stage, good_indices, merge_summaries, paper_row, read_delta, read_protocol,
    read_reachability, read_summary, scenario_name, same_protocols,
)
from riskmarl.experiments.protocol import Protocol
from riskmarl.experiments.stats import bootstrap_ci

# (csv name, eval.json metric, how the good agents are combined)
FIGURES = (
    ("vor_good", "vor", "sum"),
    ("reward_good", "return_mean", "team"),
    ("return_var_total_good", "return_var_total", "sum"),
    ("return_var_total_undiscounted_good", "return_var_total_undiscounted", "sum"),
    ("vor_good_team", "vor", "team"),
    ("vor_continuing_good", "vor_continuing", "sum"),
)


# ---------------------------------------------------------------------- figures
def figure(summary: dict | None, metric: str, how: str):
    """(mean, lo, hi) over seeds of a good-agent figure, or None where the stage is missing.

    ``sum``: per seed, the sum over the good agents of the per-agent metric, then its
    bootstrap CI; ``team``: the metric of the good team's summed return (eval.json's own CI).
    """
    if summary is None or metric not in summary["per_seed"]:
        return None
    if how == "team":
        e = summary["mean_ci"][metric]["teams"][summary["teams"].index("good")]
        return _floats(e["mean"], *e["ci95"])
    per_seed = np.asarray(summary["per_seed"][metric], np.float64)[:, good_indices(summary)].sum(axis=1)
    return _floats(*bootstrap_ci(per_seed))


def _floats(*values):
    return tuple(float("nan") if v is None else float(v) for v in values)


def agent_ci(summary: dict | None, metric: str, i: int):
    """(mean, lo, hi) over seeds of agent i's ``metric`` (eval.json's bootstrap CI), or None
    where the stage is missing."""
    if summary is None:
        return None
    e = summary["mean_ci"][metric]["agents"][i]
    return _floats(e["mean"], *e["ci95"])


def _satisfied(summary: dict | None):
    """(fraction of seeds where every good agent has vor <= delta, the same over all agents,
    every good agent's mean vor <= its delta, the fraction of seeds where every good agent's
    bound holds at 95% confidence) or None."""
    if summary is None or "satisfied" not in summary:
        return None
    sat = np.asarray(summary["satisfied"], bool)
    good = good_indices(summary)
    confident = np.asarray(summary.get("satisfied_95", np.zeros_like(sat)), bool)  # older eval.json: none
    return float(sat[:, good].all(axis=1).mean()), float(sat.all(axis=1).mean()), bool(
        np.all(np.asarray(summary["satisfied_mean"], bool)[good])), float(confident[:, good].all(axis=1).mean())


def per_agent(uncon: dict | None, con: dict | None, delta, seeds: int, ctrl: dict | None = None,
              reach: dict | None = None) -> list[dict]:
    """Every agent's vor and return under MADDPG, RC-MADDPG and its control, its delta and the
    seeds meeting it, by the point value and at 95% confidence (the adversaries are constrained
    too; Table 1 shows only the good agents), and ``reach``'s frontier verdict by agent name."""
    if uncon is None:
        return []
    rows = []
    for i, agent in enumerate(uncon["agents"]):
        sat = None if con is None or "satisfied" not in con else np.asarray(con["satisfied"], bool)[:, i]
        sure = None if sat is None or "satisfied_95" not in con else np.asarray(con["satisfied_95"], bool)[:, i]
        rows.append({
            "agent": agent, "delta": None if delta is None else float(delta[i]),
            "uncon_vor": agent_ci(uncon, "vor", i), "con_vor": agent_ci(con, "vor", i),
            "ctrl_vor": agent_ci(ctrl, "vor", i),
            "uncon_return": agent_ci(uncon, "return_mean", i), "con_return": agent_ci(con, "return_mean", i),
            "ctrl_return": agent_ci(ctrl, "return_mean", i),
            "satisfied": None if sat is None else f"{int(sat.sum())}/{seeds}",
            "satisfied_95": None if sure is None else f"{int(sure.sum())}/{seeds}",
            "frontier": (reach or {}).get(agent),
        })
    return rows


def own_frontier_verdicts(out: Path, scenario, mode: str) -> dict[str, dict]:
    """Per agent of a scenario, the verdict of the frontier attached to ``out`` (riskmarl
    report --frontier) that holds that agent's own team's multiplier, else one that holds
    every agent's: whether the agent's own policy can meet its bound (docs/algorithm.md,
    "Protocol")."""
    n = scenario[0]
    found: dict[str, dict] = {}
    # a team's own frontier is read after, and so overrides, one held for every agent
    for f in sorted(read_reachability(out), key=lambda f: f["held_for"] != "all"):
        for v in f["verdicts"]:
            own = f["held_for"] == "all" or (f["held_for"] == "adversaries") == (f["agents"].index(v["agent"]) < n)
            if v["scenario"] == scenario_name(scenario) and v["mode"] == mode and own:
                found[v["agent"]] = {**v, "held_for": f["held_for"], "source": f["path"]}
    return found


def frontier_text(v: dict | None) -> str:
    """An agent's reachability on its own frontier, in the frontier's own numbers."""
    if v is None:
        return "n/a"
    held = f"{v['held_for']} held"
    c = v.get("cheapest_under_delta")
    if c is None:
        return f"out of reach: lowest {v['lowest_vor']:.4f} > delta {v['delta']:.4f} ({held})"
    paper = "" if v.get("paper_cost") is None else f", paper {100 * v['paper_cost']:.1f}%"
    return f"reached at lambda {c['lambda']:g}, good-team cost {100 * c['good_team_cost']:.1f}%{paper} ({held})"


FAR_BELOW = 1.0  # an agent's flagged return is lower than its reference's by more than max(|reference|, this)


def left_the_game(agent: dict) -> tuple[float, float, str] | None:
    """(its RC-MADDPG return, its reference's, the reference's name) where a constrained agent's
    own mean return falls far below its reference's, the control's (else MADDPG's): under the
    reference's 95% CI and lower by more than max(|the reference's mean|, ``FAR_BELOW``), i.e. an
    agent at least twice as badly off, which may have stopped playing the game to keep its
    variance low (docs/usage.md, "Reading the tables"); else None."""
    con = agent["con_return"]
    has_control = agent["ctrl_return"] is not None
    name, ref = ("control", agent["ctrl_return"]) if has_control else ("MADDPG", agent["uncon_return"])
    if con is None or ref is None or not (np.isfinite(con[0]) and np.isfinite(ref[0])):
        return None
    if con[0] < ref[1] and ref[0] - con[0] > max(abs(ref[0]), FAR_BELOW):
        return con[0], ref[0], name
    return None


# what the terminal says beside the paper's VOR (docs/results.md, "Readings of the paper's VOR scale")
VOR_SCALE_NOTE = ("vor: ours is E_s0[Var(R|s0)] of the discounted 25-step return; the paper's VOR, undefined, "
                  "is 10-70x larger and matches no reading of ours (docs/results.md, \"Readings of the paper's "
                  "VOR scale\")")


def per_agent_cells(row: dict, agent: dict, mark=("**", "**"), sep: str | None = " ") -> list[str]:
    """N,M, mode, agent, MADDPG vor, delta, RC-MADDPG vor (bold if its mean <= delta), seeds
    satisfied (point; at 95% confidence), the control's vor, the three returns, the own frontier's verdict."""
    con = agent["con_vor"]
    bold = con is not None and agent["delta"] is not None and con[0] <= agent["delta"]
    sat = "n/a" if agent["satisfied"] is None else f"{agent['satisfied']} ({agent['satisfied_95'] or 'n/a'})"
    return [f"{row['scenario'][0]},{row['scenario'][1]}", row["method"], agent["agent"],
            ci_text(agent["uncon_vor"], 4, sep=sep), _num(agent["delta"], 4), ci_text(con, 4, bold, mark, sep), sat,
            ci_text(agent["ctrl_vor"], 4, sep=sep), ci_text(agent["uncon_return"], 2, sep=sep),
            ci_text(agent["con_return"], 2, sep=sep), ci_text(agent["ctrl_return"], 2, sep=sep),
            frontier_text(agent["frontier"])]


PER_AGENT_HEADER = ["N,M", "mode", "agent", "MADDPG vor", "delta", "RC-MADDPG vor", "satisfied (95%)",
                    "control vor", "MADDPG return", "RC-MADDPG return", "control return", "own frontier"]


def task_title(protocol: Protocol) -> str:
    """The environment's name as the plots and tables print it."""
    return envs.title(protocol.task)


def collect(out: Path, more: tuple[Path, ...] = ()) -> tuple[str, Protocol, list[dict]]:
    """(preset, protocol, one row per (scenario, constraint mode)) from ``out``'s saved results,
    joined with those of ``more``: reproductions of the same protocol at other seeds, with
    ``out``'s deltas (``reproduce --delta-from``)."""
    record, protocol = read_protocol(out)
    parts = (out, *more)
    protocol = dataclasses.replace(protocol, seeds=sum(read_protocol(p)[1].seeds for p in parts))

    def stage_summary(rel: str) -> dict | None:  # a stage over every part's seeds, None until all have it
        found = [read_summary(p / rel) for p in parts]
        return None if None in found else found[0] if len(found) == 1 else merge_summaries(found)

    rows = []
    for s in protocol.scenarios:
        scn = scenario_name(s)
        uncon = stage_summary(f"{scn}/{Stage('maddpg').name}")
        deltas = [read_delta(p / scn) for p in parts]
        delta = deltas[0]
        if any(d is not None and d != delta for d in deltas[1:]):
            raise UsageError(f"{', '.join(p.name for p in parts)} have other deltas for {scn}: a reproduction "
                             f"of other seeds takes the first one's (reproduce --delta-from {out})")
        for mode in protocol.modes:
            con = stage_summary(f"{scn}/{Stage('rc-maddpg', mode).name}")
            ctrl = stage_summary(f"{scn}/{Stage('rc-maddpg', mode, 0.0).name}") if protocol.control else None
            row = {"scenario": s, "constraint": mode, "method": mode, "reproduction": None,
                   "seeds": protocol.seeds, "episodes": protocol.episodes}
            for prefix, summary in (("uncon", uncon), ("con", con), ("ctrl", ctrl)):
                for name, metric, how in FIGURES:
                    row[f"{prefix}_{name}"] = figure(summary, metric, how)
            good = good_indices(uncon) if uncon else list(range(s[0], s[0] + s[1]))
            row["delta"] = delta
            row["delta_good"] = None if delta is None else float(np.sum(np.asarray(delta)[good]))
            row["satisfied"] = _satisfied(con)
            row["con_vor_critic_good"] = figure(con, "vor_critic", "sum")
            row["vor_critic_compare_with"] = con.get("vor_critic_compare_with") if con else None
            row["paper"] = paper_row(protocol, s)
            unknown = {"train_seconds": None, "eval_seconds": None, "machine": None}  # eval.json from before it was kept
            row["wall"] = {k: v and v.get("wall", unknown) for k, v in (("maddpg", uncon), ("con", con), ("ctrl", ctrl))}
            row["agents"] = per_agent(uncon, con, delta, protocol.seeds, ctrl, own_frontier_verdicts(out, s, mode))
            rows.append(row)
    return record["preset"], protocol, rows


def collect_combined(out: Path) -> tuple[str, str, Protocol, list[dict]]:
    """The rows of every method in ``out`` (:func:`same_protocols`: its reproductions of other
    seeds joined), each labelled with its first folder, per scenario in one table: methods
    compared against the same MADDPG runs (``reproduce --maddpg-from``): (their presets, their
    description, the shared protocol, rows). Refused unless they share the training length and
    evaluation, and every delta they both have; their seeds may differ (each row says its own)."""
    methods = same_protocols(out)
    if not methods:
        raise UsageError(f"{out} holds no reproduction (no {PROTOCOL_JSON} in it or in a folder in it)")
    first, rows, deltas, described, presets = None, [], {}, [], []
    for parts in methods:
        sub = parts[0]
        record, own = read_protocol(sub)
        _, protocol, sub_rows = collect(sub, tuple(parts[1:]))
        shared = {"training_episodes": protocol.episodes, **protocol.evaluation()}
        if first is None:
            first = (sub, protocol, shared)
        elif shared != first[2]:
            diffs = [f"{k}: {first[2][k]!r} in {first[0].name}, {v!r} in {sub.name}" for k, v in shared.items()
                     if first[2][k] != v]
            raise UsageError(f"{out}: its reproductions are not comparable:\n  " + "\n  ".join(diffs))
        for r in sub_rows:
            s = tuple(r["scenario"])
            if r["delta"] is not None and deltas.setdefault(s, (sub, r["delta"]))[1] != r["delta"]:
                raise UsageError(f"{out}: {sub.name} and {deltas[s][0].name} have other deltas for "
                                 f"{scenario_name(s)}: their MADDPG runs differ (use reproduce --maddpg-from)")
            rows.append({**r, "reproduction": sub.name, "method": f"{sub.name}: {r['constraint']}"})
        presets.append(record["preset"])
        overrides = ", ".join(f"{k}={v}" for k, v in record["overrides"].items() if k not in ("seed", "seeds"))
        span = lambda p: f"{p.seed}-{p.seed + p.seeds - 1}"  # noqa: E731
        joined = "" if len(parts) == 1 else (
            f", seeds {span(protocol)} from " + ", ".join(f"`{p.name}`" for p in parts)
            + f", delta_i from the MADDPG of `{sub.name}`'s seeds {span(own)} alone (the others take its deltas:"
            " reproduce --delta-from)")
        described.append(f"- `{sub.name}`: preset `{record['preset']}` (overrides: {overrides or 'none'}){joined}; "
                         f"{training_text(protocol)}. Its own report: {sub.name}/{TABLE_MD}, {sub.name}/{PLOTS}/.")
    scenarios = list(dict.fromkeys(tuple(r["scenario"]) for r in rows))
    rows.sort(key=lambda r: scenarios.index(tuple(r["scenario"])))  # stable: the reproductions' order within
    text = "\n".join(["mode = reproduction: constraint mode, one row each:", "", *described])
    return ", ".join(dict.fromkeys(presets)), text, dataclasses.replace(first[1], scenarios=tuple(scenarios)), rows


# ---------------------------------------------------------------------- tables
def ci_text(x, digits: int = 3, bold: bool = False, mark=("**", "**"), sep: str | None = " ") -> str:
    """``mean [lo, hi]`` of ``x = (mean, lo, hi)``, ``sep`` between them; the mean alone where
    ``sep`` is None (the compact terminal tables)."""
    if x is None or not np.isfinite(x[0]):
        return "n/a"
    m, lo, hi = x
    head = f"{m:.{digits}f}"
    if bold:
        head = f"{mark[0]}{head}{mark[1]}"
    return head if sep is None else f"{head}{sep}[{lo:.{digits}f}, {hi:.{digits}f}]"


def _num(v, digits: int = 3, bold: bool = False, mark=("**", "**")) -> str:
    if v is None:
        return "n/a"
    return f"{mark[0]}{v:.{digits}f}{mark[1]}" if bold else f"{v:.{digits}f}"


def _sat_text(row) -> str:
    """Seeds whose good agents all meet their bounds: by the point value (at 95% confidence)."""
    if row["satisfied"] is None:
        return "n/a"
    n = row["seeds"]
    return f"{round(row['satisfied'][0] * n)}/{n} ({round(row['satisfied'][3] * n)}/{n})"


TABLE1_HEADER = ["N,M", "mode", "uncon. vor", "paper", "uncon. reward", "paper", "delta", "paper",
                 "con. vor", "paper", "satisfied (95%)", "con. reward", "paper", "control vor", "control reward"]


def table1_cells(row: dict, mark=("**", "**"), sep: str = " ") -> list[str]:
    """One row of Table 1 as text, ours and the paper's alternating; ``mark`` wraps the
    satisfied (bold) entries, ``sep`` separates a mean from its CI."""
    p = row["paper"] or {}
    ok = bool(row["satisfied"] and row["satisfied"][2])
    paper_ok = bool(p) and p["con_vor"] <= p["delta"]
    ci = lambda key, digits=3, bold=False: ci_text(row[key], digits, bold, mark, sep)  # noqa: E731
    num = lambda key, digits=3, bold=False: _num(p.get(key), digits, bold, mark)  # noqa: E731
    return [
        f"{row['scenario'][0]},{row['scenario'][1]}", row["method"],
        ci("uncon_vor_good"), num("uncon_vor"),
        ci("uncon_reward_good", 2), num("uncon_reward", 2),
        _num(row["delta_good"]), num("delta"),
        ci("con_vor_good", bold=ok), num("con_vor", bold=paper_ok),
        _sat_text(row),
        ci("con_reward_good", 2), num("con_reward", 2),
        ci("ctrl_vor_good"), ci("ctrl_reward_good", 2),
    ]


def duration_text(seconds: float | None) -> str:
    if seconds is None:
        return "n/a"
    return f"{seconds / 60:.1f} min" if seconds < 3600 else f"{seconds / 3600:.2f} h"


def wall_rows(rows: list[dict]) -> list[list[str]]:
    """Per stage (MADDPG once per scenario): its training and evaluation wall time, summed over
    its jobs, and the machine, from eval.json's ``wall``."""
    def cells(scenario, stage, wall):
        if wall is None:
            return None
        return [f"{scenario[0]},{scenario[1]}", stage, duration_text(wall["train_seconds"]),
                duration_text(wall["eval_seconds"]), wall["machine"] or "n/a"]
    out, seen = [], set()
    for r in rows:
        s = tuple(r["scenario"])
        todo = [] if s in seen else [("MADDPG", r["wall"]["maddpg"])]
        seen.add(s)
        todo += [(f"RC-MADDPG {r['method']}", r["wall"]["con"]), (f"control {r['method']}", r["wall"]["ctrl"])]
        out += [c for c in (cells(s, name, w) for name, w in todo) if c]
    return out


def md_table(header: list[str], rows: list[list[str]], right_from: int = 2) -> str:
    align = ["---" if i < right_from else "---:" for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def training_text(protocol: Protocol) -> str:
    """How a protocol trains, in words: the time limit, the critics' input, other settings."""
    boot = "bootstrap through the time limit" if protocol.bootstrap_at_time_limit else "no bootstrap at the time limit"
    extra = ", ".join(f"{k_}={v}" for k_, v in protocol.training.items())
    lam = "" if protocol.lambda_init in (None, (0.0, 0.0)) else f"; multipliers start at {list(protocol.lambda_init)}"
    return boot + (f"; other training settings: {extra}" if extra else "") + lam


def table1_markdown(preset: str, protocol: Protocol, rows: list[dict], methods: str | None = None,
                    delta_from: str | None = None) -> str:
    """Table 1 of ``rows`` as markdown. ``methods`` describes the reproductions of a combined
    report (:func:`collect_combined`); else the one protocol's training is described, and
    ``delta_from`` names the reproduction whose deltas it took (``reproduce --delta-from``)."""
    s0, k = protocol.eval_start_states, protocol.eval_rollouts
    other = [[f"{r['scenario'][0]},{r['scenario'][1]}", r["method"]]
             + [ci_text(r[f"{p}_{n}"]) for p in ("uncon", "con") for n in
                ("return_var_total_good", "return_var_total_undiscounted_good", "vor_good_team")]
             for r in rows]
    monte_carlo = lambda r: r["con_vor_continuing_good" if r["vor_critic_compare_with"] == "vor_continuing"  # noqa: E731
                              else "con_vor_good"]
    critic = [[f"{r['scenario'][0]},{r['scenario'][1]}", r["method"], r["vor_critic_compare_with"] or "n/a",
               ci_text(r["con_vor_critic_good"]), ci_text(monte_carlo(r))] for r in rows]
    how = f"; {training_text(protocol)}. " if methods is None else ". "
    seeds = " or ".join(dict.fromkeys(str(r["seeds"]) for r in rows)) or str(protocol.seeds)
    return "\n".join([
        f"# Table 1: MADDPG and RC-MADDPG on {task_title(protocol)} (preset `{preset}`)",
        "",
        f"{seeds} seeds x {protocol.episodes} training episodes per scenario and algorithm{how}"
        f"Evaluation: {protocol.eval_episodes} episodes per seed for the reward, "
        f"S={s0} start states x K={k} rollouts for vor. "
        "Ours: mean over seeds [95% bootstrap CI across seeds]; paper: its Table 1 (docs/algorithm.md, Protocol).",
        *([] if methods is None else ["", methods]),
        "",
        md_table(TABLE1_HEADER, [table1_cells(r) for r in rows]),
        "",
        "Notes:",
        "",
        "- **reward** = the good team's summed undiscounted episode return, mean over evaluation "
        "episodes (`return_mean`, team `good` in eval.json): the reading under which the paper's "
        "Reward scales with M (docs/algorithm.md, Protocol).",
        "- **vor** = E_s0[Var(R | s0)] of the discounted 25-step return (docs/algorithm.md, Metrics), per agent, "
        "summed over the good agents (for one good agent: that agent's). The paper does not say whether "
        "its VOR is per agent or per team; it scales with M, and its VOR-delta is exactly half its VOR, "
        "as this sum is. The adversaries are constrained too (their deltas are in delta.json and table1.csv).",
        "- **mode** = RC-MADDPG's constraint mode (Config.constraint; MADDPG's columns repeat per mode).",
        "- **delta** = the sum over the good agents of delta_i = 0.5 x (MADDPG's vor_i, mean over seeds)"
        + ("." if delta_from is None else f", taken from `{delta_from}` (reproduce --delta-from): the mean over "
           "its seeds, not these."),
        "- **bold**: every good agent's mean vor over the seeds is <= its delta (the point value, "
        "as the paper bolds VOR <= delta). **satisfied** = the seeds whose good agents all have "
        "vor_i <= delta_i; in brackets, the seeds where that holds at 95% confidence (each good agent's "
        "vor_i + 1.645 x its standard error over the start states <= delta_i; docs/algorithm.md, Metrics).",
        "- **control** = RC-MADDPG with its multiplier held at 0: the same critics, step sizes and seeds "
        "without the constraint, so RC-MADDPG against the control is what the constraint itself changes.",
        "",
        "Every agent, adversaries included (vor and undiscounted return per agent; bold = mean vor <= delta):",
        "",
        md_table(PER_AGENT_HEADER, [per_agent_cells(r, a) for r in rows for a in r["agents"]], right_from=3),
        "",
        "**own frontier** = whether the agent's bound is reachable at all, from the frontiers attached with "
        "`riskmarl report OUT --frontier DIR` (in their own numbers: their MADDPG runs give their delta): "
        "the frontier holding the multiplier of the agent's own team, the other team's at 0, else the one "
        "holding every agent's. In the game an agent chooses only its own policy, so a bound its own "
        "frontier never reaches is out of its reach, not a failure of the method (docs/algorithm.md, Protocol). "
        "Reached: of the points with mean vor <= delta, the least relative cost in the good team's return.",
        "",
        "Other readings of the paper's VOR (good agents; uncon. = MADDPG, con. = RC-MADDPG): "
        "the total variance of the discounted return across episodes, start states included "
        "(`return_var_total`), the same of the undiscounted return, both summed over the good agents, "
        "and the vor of the good team's summed return (`vor`, team `good`):",
        "",
        md_table(["N,M", "mode", "uncon. var total", "uncon. var total undisc.", "uncon. team vor",
                   "con. var total", "con. var total undisc.", "con. team vor"], other),
        "",
        "RC-MADDPG's critics' own estimate of the good agents' vor at the evaluation start states "
        "(`vor_critic`), against the Monte Carlo figure that matches how they were trained "
        "(`vor_continuing` when they bootstrap through the time limit, else `vor`):",
        "",
        md_table(["N,M", "mode", "compared with", "vor_critic", "Monte Carlo"], critic),
        "",
        "Wall time of each stage, all its seeds (training over every resumption; n/a: not recorded "
        "by the riskmarl that ran it), and the machine:",
        "",
        md_table(["N,M", "stage", "training", "evaluation", "machine"], wall_rows(rows)),
        "",
    ])


def table1_csv(rows: list[dict]) -> str:
    header = ["scenario", "N", "M", "constraint", "reproduction", "seeds", "episodes"]
    for prefix in ("uncon", "con", "ctrl"):
        for name, _, _ in FIGURES:
            header += [f"{prefix}_{name}", f"{prefix}_{name}_ci_lo", f"{prefix}_{name}_ci_hi"]
    header += ["delta_good", "delta_per_agent", "satisfied_fraction_good", "satisfied_fraction_all_agents",
               "satisfied_mean_good", "satisfied_95_fraction_good", "con_vor_critic_good", "vor_critic_compare_with",
               "paper_uncon_vor", "paper_uncon_reward", "paper_delta", "paper_con_vor", "paper_con_reward"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    blank = lambda x, n: list(x) if x is not None else [""] * n  # noqa: E731
    for r in rows:
        line = [scenario_name(r["scenario"]), *r["scenario"], r["constraint"], r["reproduction"] or "", r["seeds"],
                r["episodes"]]
        for prefix in ("uncon", "con", "ctrl"):
            for name, _, _ in FIGURES:
                line += blank(r[f"{prefix}_{name}"], 3)
        line += ["" if r["delta_good"] is None else r["delta_good"],
                 "" if r["delta"] is None else ";".join(repr(d) for d in r["delta"])]
        line += blank(r["satisfied"], 4)
        line += [blank(r["con_vor_critic_good"], 3)[0], r["vor_critic_compare_with"] or ""]
        p = r["paper"] or {}
        line += [p.get(k, "") for k in ("uncon_vor", "uncon_reward", "delta", "con_vor", "con_reward")]
        w.writerow(line)
    return buf.getvalue()
