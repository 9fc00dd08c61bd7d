"""What the studies do again and again, as tools: compare evaluated runs side by side
(:func:`compare`), keep a run's or a reproduction's results without what only training needs
(:func:`keep`), and pool reproductions of one protocol at disjoint seeds into one folder with
one Table 1 (:func:`pool`).

Everything is read from the saved results (eval.json, protocol.json) with the readers of
:mod:`riskmarl.experiments.report`; a bound is met as eval.json records it (``satisfied`` and
``satisfied_95`` of :mod:`riskmarl.experiments.evaluate`).
"""

from __future__ import annotations

import csv
import dataclasses
import fnmatch
import io
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from riskmarl.errors import UsageError
from riskmarl.experiments.files import check_output_dir, check_output_file, write_text
from riskmarl.experiments.layout import (CONFIG, EVAL_JSON, PROTOCOL_JSON, read_protocol, read_summary,
                                         scenario_name, stages)
from riskmarl.experiments.report import Report, write_combined_report
from riskmarl.experiments.tables import agent_ci, ci_text, collect_combined, figure, md_table


# ---------------------------------------------------------------------- compare
@dataclasses.dataclass
class Compared:
    """One evaluated run (a training run or a reproduction's stage) as :func:`compare` reads it."""

    path: Path
    summary: dict

    @property
    def algo(self) -> str:
        """The algorithm, and the measure its bound is on where it is not vor."""
        settings = self.summary["settings"]
        return settings["algo"] + (" (cvar)" if self.cvar else "")

    @property
    def cvar(self) -> bool:
        """The bound is on cvar_total (>= delta), not on vor (<= delta)."""
        return self.summary["settings"].get("risk") == "cvar" and "delta" in self.summary

    @property
    def seeds(self) -> int:
        return len(self.summary["seeds"])

    def good_team_return(self):
        """(mean, lo, hi) over seeds of the good team's summed undiscounted return."""
        return figure(self.summary, "return_mean", "team")

    def within(self, i: int) -> tuple[int, int] | None:
        """Agent i's seeds within its bound: by the point value and at 95% confidence (None
        where eval.json has no bound, or, for the second, none recorded)."""
        s = self.summary
        if "satisfied" not in s:
            return None
        point = int(np.asarray(s["satisfied"], bool)[:, i].sum())
        return point, int(np.asarray(s["satisfied_95"], bool)[:, i].sum()) if "satisfied_95" in s else None


def compared_runs(paths: list[Path]) -> list[Compared]:
    """Every evaluated run of ``paths``: a folder with an eval.json is one; a reproduction or
    frontier (protocol.json) gives each of its evaluated stages, scenario by scenario."""
    if not paths:
        raise UsageError("name at least one RUN")
    found = []
    for path in paths:
        if (path / EVAL_JSON).is_file():
            found.append(Compared(path, read_summary(path)))
        elif (path / PROTOCOL_JSON).is_file():
            protocol = read_protocol(path)[1]
            dirs = [path / scenario_name(s) / stage.name for s in protocol.scenarios for stage in stages(protocol)]
            runs = [Compared(d, summary) for d in dirs if (summary := read_summary(d)) is not None]
            if not runs:
                raise UsageError(f"{path}: no stage of this reproduction is evaluated yet")
            found += runs
        else:
            raise UsageError(f"{path} is not an evaluated run (no {EVAL_JSON}) nor a reproduction (no {PROTOCOL_JSON})")
    return found


def _cost(run: Compared, base: Compared) -> str:
    """The good team's return of ``run`` against that of ``base``: its relative cost."""
    ours, theirs = run.good_team_return()[0], base.good_team_return()[0]
    return f"{(theirs - ours) / abs(theirs):+.1%}" if theirs else "n/a"


def _within_text(run: Compared, i: int) -> str:
    w = run.within(i)
    if w is None:
        return "n/a"
    return f"{w[0]}/{run.seeds} ({'n/a' if w[1] is None else f'{w[1]}/{run.seeds}'})"


RUN_HEADER = ["#", "run", "algo", "seeds", "good team return", "cost"]


def run_cells(runs: list[Compared], sep: str = " ", folder: Path | None = None) -> list[list[str]]:
    """Per run: its number, path (relative to ``folder``), algorithm, seeds, the good team's
    return [95% CI] and its cost against the first run's (positive: less return)."""
    return [[str(n), str(r.path if folder is None else r.path.absolute().relative_to(folder)), r.algo, str(r.seeds),
             ci_text(r.good_team_return(), 2, sep=sep), "" if n == 1 else _cost(r, runs[0])]
            for n, r in enumerate(runs, 1)]


def common_folder(runs: list[Compared]) -> Path:
    """The folder every run is in, absolute (the paths given may mix relative and absolute)."""
    return Path(os.path.commonpath([r.path.absolute().parent for r in runs]))


def _shown(folder: Path) -> Path:
    """``folder`` relative to the working directory where it is in it, else absolute."""
    return folder.relative_to(Path.cwd()) if folder.is_relative_to(Path.cwd()) else folder


def agent_header(runs: list[Compared]) -> list[str]:
    """The columns of :func:`agent_cells`."""
    cvar = ["cvar_total"] if any(r.cvar for r in runs) else []
    return ["#", "agent", "vor [95% CI]", *cvar, "delta", "within (95%)", "return"]


def agent_cells(runs: list[Compared], sep: str = " ") -> list[list[str]]:
    """Per run and agent: vor [95% CI] (cvar_total too where a run's bound is on it), its delta,
    the seeds within it (at 95% confidence) and the agent's own undiscounted return."""
    cvar = any(r.cvar for r in runs)
    rows = []
    for n, r in enumerate(runs, 1):
        s = r.summary
        for i, agent in enumerate(s["agents"]):
            extra = [ci_text(agent_ci(s, "cvar_total", i), 2, sep=sep) if r.cvar else ""] if cvar else []
            rows.append([str(n), agent, ci_text(agent_ci(s, "vor", i), 4, sep=sep), *extra,
                         f"{s['delta'][i]:.4g}" if "delta" in s else "", _within_text(r, i),
                         f"{agent_ci(s, 'return_mean', i)[0]:.2f}"])
    return rows


def compare_markdown(runs: list[Compared]) -> str:
    """The runs, then every agent of each: the two tables :func:`print_compare` prints."""
    return "\n".join([md_table(RUN_HEADER, run_cells(runs), right_from=3), "",
                      md_table(agent_header(runs), agent_cells(runs)), ""])


CSV_METRICS = ("vor", "vor_continuing", "vor_critic", "cvar_total", "return_mean")  # each where eval.json has it


def compare_csv(runs: list[Compared]) -> str:
    """One row per run and agent, every figure in a column of its own, CIs as lo and hi."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["run", "algo", "seeds", "agent", *(f"{m}{x}" for m in CSV_METRICS for x in ("", "_ci_lo", "_ci_hi")),
                "bound_on", "delta", "within", "within_95", "good_team_return", "good_team_return_ci_lo",
                "good_team_return_ci_hi"])
    for r in runs:
        s = r.summary
        for i, agent in enumerate(s["agents"]):
            figures = [x for m in CSV_METRICS for x in (agent_ci(s, m, i) if m in s["mean_ci"] else ("", "", ""))]
            bound = [("cvar_total" if r.cvar else "vor"), s["delta"][i]] if "delta" in s else ["", ""]
            w.writerow([r.path, s["settings"]["algo"], r.seeds, agent, *figures, *bound,
                        *("" if x is None else x for x in r.within(i) or (None, None)), *r.good_team_return()])
    return buf.getvalue()


def print_compare(runs: list[Compared], console=None) -> None:
    """The two tables on the terminal (rich), within its width (80 columns off a terminal):
    the runs' paths relative to the folder they are all in, each CI under its mean, a gap
    between two runs."""
    from rich import box
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    folder = common_folder(runs)
    tables = ((f"runs in {_shown(folder)}; cost = how far the good team's return falls below #1's",
               RUN_HEADER, run_cells(runs, "\n", folder), 3),
              ("every agent: mean [95% CI] over seeds; within = seeds within the run's bound (at 95% confidence)",
               agent_header(runs), agent_cells(runs, "\n"), 2))
    for title, header, rows, left in tables:  # left: the columns aligned left
        table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False,
                      collapse_padding=True)
        for i, h in enumerate(header):  # only a run's path folds; a two-word header takes two lines
            table.add_column(h.replace(" (", "\n("), justify="left" if i < left else "right", overflow="fold",
                             no_wrap=h != "run")
        for row, after in zip(rows, rows[1:] + [None]):
            table.add_row(*row, end_section=after is not None and after[0] != row[0])  # a gap between runs
        console.print(table)
        console.print()


def compare(paths: list[Path], csv_path: Path | None = None, md_path: Path | None = None) -> list[Compared]:
    """Read ``paths`` (:func:`compared_runs`), print them side by side and write the tables asked for."""
    for path, option in ((csv_path, "--csv"), (md_path, "--md")):
        if path is not None:
            check_output_file(path, option)
    runs = compared_runs(paths)
    print_compare(runs)
    for path, text in ((csv_path, compare_csv), (md_path, compare_markdown)):
        if path is not None:
            write_text(path, text(runs))
            print(f"wrote {path}")
    return runs


# ---------------------------------------------------------------------- keep
# what `riskmarl report` rebuilds tables and plots from and what others re-analyse; not the
# parameters, checkpoints (replay), raw returns (eval_returns.npz) or compilation cache
KEEP = ("protocol.json", "delta.json", "eval.json", "config.json", "metrics.csv", "reachability.json",
        "table1.md", "table1.csv", "frontier.md", "frontier.csv", "frontier.json", "*.png")


def kept_files(src: Path) -> list[Path]:
    """The files of ``src`` to keep, relative to it: a training job's only once it is evaluated."""
    unfinished = lambda d: (d / CONFIG).exists() and not (d / EVAL_JSON).exists()  # noqa: E731
    return sorted(p.relative_to(src) for p in src.rglob("*")
                  if p.is_file() and ".jax_cache" not in p.relative_to(src).parts and not unfinished(p.parent)
                  and any(fnmatch.fnmatch(p.name, k) for k in KEEP))


def _check_source(src: Path, dest: Path) -> list[Path]:
    """The files :func:`kept_files` keeps of ``src``, refusing a ``src`` without results or
    with ``dest`` inside it."""
    if not src.is_dir():
        raise UsageError(f"{src} is not a folder")
    if dest.resolve().is_relative_to(src.resolve()):
        raise UsageError(f"{dest} is inside {src}; keep its results elsewhere")
    files = kept_files(src)
    if not files:
        raise UsageError(f"{src} holds no evaluated results (no {EVAL_JSON} of a finished run)")
    return files


def _copy(src: Path, files: list[Path], dest: Path) -> None:
    """``files`` (relative) of ``src`` into ``dest``, with their times."""
    for rel in files:
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / rel, dest / rel)


class _NewFolder:
    """A folder ``dest`` made whole or not at all: filled in a temp folder beside it, renamed to
    ``dest`` on leaving the ``with`` block without an error, removed otherwise."""

    def __init__(self, dest: Path, option: str):
        if dest.exists() or dest.is_symlink():
            raise UsageError(f"{dest} exists; {option} must be a new folder")
        check_output_dir(dest.parent, option)
        self.dest = dest

    def __enter__(self) -> Path:
        self.dest.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(dir=self.dest.parent, prefix=f".{self.dest.name}.", suffix=".tmp"))
        return self.tmp

    def __exit__(self, kind, error, trace) -> None:
        if kind is None and not self.dest.exists():
            os.rename(self.tmp, self.dest)
            return
        shutil.rmtree(self.tmp, ignore_errors=True)
        if kind is None:  # made meanwhile by someone else
            raise UsageError(f"{self.dest} exists; it was made while its results were copied")


def keep(src: Path, dest: Path) -> list[Path]:
    """Copy the results of ``src`` (a training run, a stage, a reproduction or frontier, or a
    folder of them) to the new folder ``dest``, atomically; returns the files, relative."""
    new = _NewFolder(dest, "DEST")
    files = _check_source(src, dest)
    with new as tmp:
        _copy(src, files, tmp)
    return files


# ---------------------------------------------------------------------- pool
def _pooled_names(repros: list[Path]) -> list[str]:
    """Each reproduction's folder name in the pool; a name taken by an earlier one gets the
    reproduction's seeds appended (``method``, ``method-10-29``)."""
    names: list[str] = []
    for path in repros:
        protocol = read_protocol(path)[1]
        name = path.resolve().name
        if name in names:
            name = f"{name}-{protocol.seed}-{protocol.seed + protocol.seeds - 1}"
        if name in names:
            raise UsageError(f"{path}: two reproductions named {name} with the same seeds")
        names.append(name)
    return names


def pool(out: Path, repros: list[Path]) -> Report:
    """Keep the results of ``repros`` (:func:`keep`) in the new folder ``out``, one subfolder
    each, and write its Table 1 (``riskmarl report`` on a folder of reproductions): the seeds
    of those of one protocol joined, other methods against the same MADDPG beside them.
    Refused, before ``out`` is made, where their seeds overlap or they do not compare."""
    if not repros:
        raise UsageError("name at least one REPRO")
    new = _NewFolder(out, "OUT")
    names = _pooled_names(repros)
    sources = [(path, _check_source(path, out)) for path in repros]
    with new as tmp:
        for name, (path, files) in zip(names, sources):
            _copy(path, files, tmp / name)
        try:
            collect_combined(tmp)  # refuses overlapping seeds, other deltas, other evaluations
        except UsageError as e:
            raise UsageError(str(e).replace(str(tmp), str(out))) from None
    return write_combined_report(out)
