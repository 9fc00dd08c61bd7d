"""The results on disk: every file and folder name of a training run and of a reproduction, and
the readers and writers of their files (protocol.json, eval.json with eval_returns.npz,
delta.json, metrics.csv, reachability.json); the joining of reproductions of one protocol at
other seeds; and the paper's Table 1, kept as data (paper_table1.json).

A training run (:mod:`riskmarl.experiments.run`) holds config.json, checkpoint.npz,
params.npz and metrics.csv, and once evaluated eval.json and eval_returns.npz
(docs/eval-schema.md). A reproduction (:mod:`riskmarl.experiments.reproduce`) holds
protocol.json and per scenario ``NvM/`` (:func:`scenario_name`) with delta.json and one folder
per stage (``Stage.name``), each of jobs ``seeds_<first>-<last>/`` (:func:`group_name`, a run
each) and the stage's merged evaluation; its report adds table1.md, table1.csv and plots/, a
frontier frontier.md, frontier.csv and frontier.json.
"""

from __future__ import annotations

import csv
import functools
import io
import json
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

from riskmarl.errors import UsageError
from riskmarl.experiments.eval_stats import json_nested, mean_ci, satisfied
from riskmarl.experiments.files import write_json, write_npz, write_text
from riskmarl.experiments.protocol import LEGACY_MODES, Protocol

# a training run
CONFIG = "config.json"
CHECKPOINT = "checkpoint.npz"
PARAMS = "params.npz"
METRICS = "metrics.csv"
CRITICS = ("q", "moment", "penalised")  # the critic kinds metrics.csv has a loss column for
METRIC_COLUMNS = [
    "frame", "episode", "seed", "agent", "return_mean", "q_loss", "moment_loss", "penalised_loss",
    "actor_loss", "q_mean", "lambda", "risk_s0", "delta",
]
LOCK = ".riskmarl.lock"  # held by the riskmarl training into the folder (and a reproduction's)
# its evaluation, and a stage's over all its jobs
EVAL_JSON = "eval.json"
EVAL_NPZ = "eval_returns.npz"
# a reproduction
PROTOCOL_JSON = "protocol.json"
DELTA_JSON = "delta.json"
CACHE_DIR = ".jax_cache"
REACHABILITY_JSON = "reachability.json"
# its report, or a frontier's
TABLE_MD = "table1.md"
TABLE_CSV = "table1.csv"
FRONTIER_MD = "frontier.md"
FRONTIER_CSV = "frontier.csv"
FRONTIER_JSON = "frontier.json"
PLOTS = "plots"
RUN_PLOT = "learning.png"
SCATTER_PLOT = "reward_vs_vor.png"


# ---------------------------------------------------------------------- names
def scenario_name(scenario) -> str:
    return f"{scenario[0]}v{scenario[1]}"


class Stage(NamedTuple):
    """One algorithm of a scenario: MADDPG, or RC-MADDPG by one method (``Protocol.modes``) with its
    multiplier learned (``held`` None) or held at ``held`` (0: the control; a frontier's points)."""

    algo: str
    mode: str | None = None
    held: float | None = None

    @property
    def name(self) -> str:
        """``maddpg``, ``rc-maddpg-<method>`` or ``rc-maddpg-<method>-lambda<held>``: the stage's folder."""
        if self.algo == "maddpg":
            return self.algo
        return f"{self.algo}-{self.mode}" + ("" if self.held is None else f"-lambda{self.held:g}")


def stages(protocol: Protocol) -> list[Stage]:
    """Every algorithm the protocol trains, MADDPG first: per method the learned multiplier (and
    for the first its control), or a frontier's held multipliers."""
    if protocol.frontier:
        return [Stage("maddpg")] + [Stage("rc-maddpg", m, h) for m in protocol.modes for h in protocol.frontier]
    # before 0.3 every constraint mode had its control
    controlled = protocol.modes if set(protocol.modes) <= set(LEGACY_MODES) else protocol.modes[:1]
    held = lambda m: [None, 0.0] if protocol.control and m in controlled else [None]  # noqa: E731
    return [Stage("maddpg")] + [Stage("rc-maddpg", m, h) for m in protocol.modes for h in held(m)]


def group_name(first: int, last: int) -> str:
    return f"seeds_{first}-{last}"


def learning_plot(scenario) -> str:
    """A reproduction's learning curves of one scenario, in plots/."""
    return f"learning_{scenario_name(scenario)}.png"


def frontier_plot(scenario, mode: str) -> str:
    """A frontier's plot of one scenario and constraint mode, in plots/."""
    return f"frontier_{scenario_name(scenario)}_{mode}.png"


# ---------------------------------------------------------------------- protocol.json
def read_protocol(out: Path) -> tuple[dict, Protocol]:
    """protocol.json of a reproduction: the record and its Protocol."""
    path = Path(out) / PROTOCOL_JSON
    if not path.exists():
        raise UsageError(f"{out} is not a reproduction (no {PROTOCOL_JSON}); run riskmarl reproduce first")
    record = json.loads(path.read_text())
    return record, Protocol.from_json(record["settings"])


def write_protocol(out: Path, record: dict) -> None:
    """protocol.json of a new reproduction: its preset, overrides, settings and job split."""
    write_json(Path(out) / PROTOCOL_JSON, record)


# ---------------------------------------------------------------------- eval.json, eval_returns.npz
def write_eval(out_dir, summary: dict, raw: dict[str, np.ndarray]) -> tuple[Path, Path]:
    """Write ``eval.json`` (strict JSON, checked against eval.schema.json) and ``eval_returns.npz``
    atomically; returns their paths."""
    from riskmarl.experiments.schema import check_eval

    check_eval(summary)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(summary, indent=1, allow_nan=False)
    arrays = {k: np.asarray(v) for k, v in raw.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"raw[{k!r}] is an object array; eval_returns.npz holds numbers only")
    write_npz(out / EVAL_NPZ, arrays)  # eval.json last: its presence marks a finished evaluation
    write_text(out / EVAL_JSON, text)
    return out / EVAL_JSON, out / EVAL_NPZ


def read_eval(out_dir) -> tuple[dict, dict[str, np.ndarray]]:
    """``(summary, raw)`` as written by :func:`write_eval`."""
    out = Path(out_dir)
    summary = json.loads((out / EVAL_JSON).read_text())
    with np.load(out / EVAL_NPZ, allow_pickle=False) as data:
        raw = {k: data[k] for k in data.files}
    return summary, raw


def evaluated(path) -> bool:
    """A finished evaluation: eval.json and its raw returns are both in ``path``."""
    return (Path(path) / EVAL_JSON).exists() and (Path(path) / EVAL_NPZ).exists()


def read_summary(stage_dir: Path) -> dict | None:
    """A stage's eval.json, None before its evaluation: the report needs no raw returns, so
    results kept without them (eval_returns.npz) rebuild it. UsageError for one that does not
    follow eval.schema.json (edited by hand, or cut short)."""
    from riskmarl.experiments.schema import check_eval

    path = stage_dir / EVAL_JSON
    if not path.exists():
        return None
    try:
        summary = json.loads(path.read_text())
        check_eval(summary)
    except ValueError as e:  # json.JSONDecodeError is one
        raise UsageError(f"{path}: {e}") from None
    return summary


def good_indices(summary: dict) -> list[int]:
    """The good agents' indices in an eval.json's lists of agents."""
    return summary["team_members"]["good"]


# ---------------------------------------------------------------------- delta.json, reachability.json
def read_delta(scenario_dir: Path) -> list[float] | None:
    """The deltas of a scenario's delta.json (one per agent), None before MADDPG gave them."""
    path = scenario_dir / DELTA_JSON
    return json.loads(path.read_text())["delta"] if path.exists() else None


def write_delta(scenario_dir: Path, record: dict) -> None:
    """A scenario's delta.json: the deltas (``delta``), and where they come from."""
    write_json(scenario_dir / DELTA_JSON, record)


def read_reachability(out: Path) -> list[dict]:
    """The frontiers attached to a reproduction (reachability.json), none before one is."""
    path = out / REACHABILITY_JSON
    return json.loads(path.read_text())["frontiers"] if path.exists() else []


def write_reachability(out: Path, frontiers: list[dict]) -> Path:
    """reachability.json of a reproduction: every frontier attached to it, with its verdicts."""
    path = out / REACHABILITY_JSON
    write_text(path, json.dumps({"frontiers": frontiers}, indent=1))
    return path


# ---------------------------------------------------------------------- metrics.csv
def read_metrics(path: Path, upto_frame: int) -> list[list]:
    """The rows of a metrics.csv (as text) up to ``upto_frame``; none before it exists."""
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.reader(f))[1:]
    return [r for r in rows if int(r[0]) <= upto_frame]


def write_metrics(path: Path, rows: list[list]) -> None:
    """A run's metrics.csv: its METRIC_COLUMNS, then one row per chunk, seed and agent; a float
    at float32's precision (7 significant digits: the training's own), not float64's 17."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(METRIC_COLUMNS)
    w.writerows([[f"{x:.7g}" if isinstance(x, (float, np.floating)) else x for x in row] for row in rows])
    write_text(path, buf.getvalue())


def jobs_with_metrics(stage_dir: Path) -> list[Path]:
    """A stage's jobs that have a metrics.csv, by first seed."""
    return sorted((p for p in stage_dir.glob("seeds_*") if (p / METRICS).exists()),
                  key=lambda p: int(p.name.split("_")[1].split("-")[0]))


def read_curves(run_dirs: list[Path], warmups: list[int]) -> dict:
    """The metrics.csv of training runs (the seeds of one configuration) as arrays: episode
    (T,), agents, and return_mean / lambda / risk_s0 / delta of shape (seeds, T, agents); NaN
    where a cell is empty, and risk_s0 NaN up to each run's ``warmups`` frame, before the first
    update (the metrics.csv of riskmarl 0.2.0 hold 0 there; before --risk cvar its column was
    named variance_s0)."""
    rows = []
    for job, warmup in zip(run_dirs, warmups):
        with (job / METRICS).open() as f:
            rows += [{"risk_s0": r.get("variance_s0")} | r | ({"risk_s0": "nan"} if int(r["frame"]) <= warmup else {})
                     for r in csv.DictReader(f)]
    episodes = sorted({int(r["episode"]) for r in rows})
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    seeds = sorted({int(r["seed"]) for r in rows})
    e_ix, a_ix, s_ix = ({v: i for i, v in enumerate(x)} for x in (episodes, agents, seeds))
    names = ("return_mean", "lambda", "risk_s0", "delta")
    arrays = {n: np.full((len(seeds), len(episodes), len(agents)), np.nan) for n in names}
    for r in rows:
        at = (s_ix[int(r["seed"])], e_ix[int(r["episode"])], a_ix[r["agent"]])
        for n in names:
            arrays[n][at] = float(r[n]) if r[n] not in ("", "nan") else np.nan
    return {"episode": np.asarray(episodes), "agents": agents, **arrays}


# ---------------------------------------------------------------------- reproductions of other seeds
def reproductions_in(out: Path) -> list[Path]:
    """The reproductions a folder of several holds: its subfolders with a protocol.json, by name."""
    return sorted(p.parent for p in Path(out).glob(f"*/{PROTOCOL_JSON}"))


def same_protocols(out: Path) -> list[list[Path]]:
    """The reproductions in ``out`` grouped by protocol: each group one method, its members the
    same preset and settings at other seeds, the first seeds' first (whose deltas the others
    take: reproduce --delta-from). Refused where seeds overlap."""
    groups: dict[str, list[tuple[Protocol, Path]]] = {}
    for sub in reproductions_in(out):
        record, protocol = read_protocol(sub)
        key = {"preset": record["preset"], **protocol.but_seeds()}
        groups.setdefault(json.dumps(key, sort_keys=True), []).append((protocol, sub))
    found = []
    for members in groups.values():
        members.sort(key=lambda m: m[0].seed)
        for (a, pa), (b, pb) in zip(members, members[1:]):
            if a.seeds_overlap(b):
                raise UsageError(f"{out}: {pa.name} and {pb.name} are the same protocol with overlapping seeds")
        found.append([p for _, p in members])
    return found


def merge_summaries(parts: list[dict]) -> dict:
    """One summary over the seeds of several of one configuration (its seeds split between
    reproductions), as summarise_returns gives from their raw returns together: the per-seed
    figures and verdicts joined in order, the means and CIs taken over all the seeds."""
    first = parts[0]
    joined = lambda key: {k: [row for p in parts for row in p[key][k]] for k in first[key]}  # noqa: E731
    per_seed, per_team = joined("per_seed"), joined("per_seed_team")
    seeds = [s for p in parts for s in p["seeds"]]
    merged = {**first, "seeds": seeds, "settings": {**first["settings"], "n_seeds": len(seeds)},
              "per_seed": per_seed, "per_seed_team": per_team, "mean_ci": {
                  k: {"agents": mean_ci(np.asarray(a, np.float64))}
                  | ({"teams": mean_ci(np.asarray(per_team[k], np.float64))} if k in per_team else {})
                  for k, a in per_seed.items()},
              "wall": merged_wall([p.get("wall") for p in parts])}
    if "jobs" in first:
        merged["jobs"] = [j for p in parts for j in p["jobs"]]
    if "delta" in first:
        above = first["settings"]["risk"] == "cvar"
        values = np.asarray(per_seed["cvar_total" if above else "vor"], np.float64)
        merged |= {k: [row for p in parts for row in p[k]] for k in ("satisfied", "satisfied_95")}
        merged["satisfied_mean"] = json_nested(satisfied(values.mean(axis=0), first["delta"], above))
    return merged


def merged_wall(walls: list[dict | None]) -> dict:
    """The ``wall`` of several runs' evaluations together: the seconds summed (None unless every
    one kept its own, as runs made before they were kept did not), and every machine."""
    total = lambda k: None if any(w is None or w[k] is None for w in walls) else sum(w[k] for w in walls)  # noqa: E731
    return {"train_seconds": total("train_seconds"), "eval_seconds": total("eval_seconds"),
            "machine": "; ".join(dict.fromkeys(w["machine"] for w in walls if w and w["machine"])) or None}


# ---------------------------------------------------------------------- the paper's numbers
@functools.cache
def _paper_table1() -> dict[str, dict]:
    return json.loads(resources.files(__package__).joinpath("paper_table1.json").read_text())["scenarios"]


def paper_row(protocol: Protocol, scenario) -> dict | None:
    """The paper's Table 1 row of a scenario (paper_table1.json: their implementation;
    definitions unstated; docs/algorithm.md, "Protocol"): Keep-Away's only (the paper has no
    other table)."""
    return _paper_table1().get(scenario_name(scenario)) if protocol.task == "keepaway" else None


def paper_reward_cost(protocol: Protocol, scenario) -> float | None:
    """The relative cost in the good team's reward of the paper's constrained policies,
    (uncon. Reward - con. Reward) / |uncon. Reward| of its Table 1 (Keep-Away only)."""
    row = paper_row(protocol, scenario)
    return None if row is None else (row["uncon_reward"] - row["con_reward"]) / abs(row["uncon_reward"])
