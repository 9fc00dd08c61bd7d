"""riskmarl compare, pool and keep on hand-made results: eval.json files written here (their
figures chosen so that every verdict is known), no training."""

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from riskmarl.cli import main
from riskmarl.experiments.eval_stats import satisfied, satisfied_95
from riskmarl.experiments.protocol import resolve
from riskmarl.experiments.stats import bootstrap_ci
from riskmarl.experiments.tools import compared_runs, kept_files, print_compare

AGENTS = ["adversary_0", "agent_0"]


def _ci(per_seed) -> list[dict]:
    mean, lo, hi = bootstrap_ci(np.asarray(per_seed, np.float64), n_resamples=200)
    return [{"mean": float(m), "ci95": [float(a), float(b)]} for m, a, b in zip(mean, lo, hi)]


def write_eval(folder: Path, vor, returns, seeds, delta=None, algo="maddpg", risk="variance", cvar_total=None,
               se=0.001) -> Path:
    """An eval.json of ``seeds`` with per-seed vor and returns (seeds x 2 agents), as evaluate
    writes it; with ``delta`` its verdicts (on cvar_total where ``risk`` is cvar)."""
    vor, returns = np.asarray(vor, float), np.asarray(returns, float)
    per_seed = {"vor": vor, "vor_se": np.full_like(vor, se), "return_mean": returns}
    if cvar_total is not None:
        per_seed |= {"cvar_total": np.asarray(cvar_total, float), "cvar_total_se": np.full_like(vor, se)}
    per_team = {"return_mean": returns, "vor": vor}  # one agent per team
    summary = {"settings": {"algo": algo, "risk": risk, "n_seeds": len(seeds)}, "seeds": list(seeds),
               "agents": AGENTS, "teams": ["adversaries", "good"],
               "team_members": {"adversaries": [0], "good": [1]},
               "per_seed": {k: v.tolist() for k, v in per_seed.items()},
               "per_seed_team": {k: v.tolist() for k, v in per_team.items()},
               "mean_ci": {k: {"agents": _ci(v)} | ({"teams": _ci(per_team[k])} if k in per_team else {})
                           for k, v in per_seed.items()}}
    if delta is not None:
        above = risk == "cvar"
        values, errors = (per_seed["cvar_total"], per_seed["cvar_total_se"]) if above else (vor, per_seed["vor_se"])
        summary |= {"delta": list(delta), "satisfied": satisfied(values, delta, above).tolist(),
                    "satisfied_95": satisfied_95(values, errors, delta, above).tolist(),
                    "satisfied_mean": satisfied(values.mean(axis=0), delta, above).tolist()}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "eval.json").write_text(json.dumps(summary))
    return folder


MADDPG = dict(vor=[[0.06, 0.010], [0.07, 0.012], [0.08, 0.014]], returns=[[-1.0, -8.0], [-1.2, -7.0], [-1.1, -7.5]])
# delta = half of MADDPG's mean vor; the good agent is within it at seeds 0 and 2, at 95% confidence at seed 0
DELTA = [0.035, 0.006]
RC = dict(vor=[[0.030, 0.0040], [0.034, 0.0070], [0.040, 0.0059]], returns=[[-2.0, -8.0], [-2.5, -9.0], [-2.2, -8.5]])


@pytest.fixture
def runs(tmp_path) -> tuple[Path, Path]:
    return (write_eval(tmp_path / "maddpg", **MADDPG, seeds=[0, 1, 2]),
            write_eval(tmp_path / "rc", **RC, seeds=[0, 1, 2], delta=DELTA, algo="rc-maddpg"))


def test_compare_prints_every_agent_within_80_columns(runs, capsys):
    console = Console(width=80, record=True, file=io.StringIO())
    print_compare(compared_runs(list(runs)), console)
    text = console.export_text()
    assert max(map(len, text.splitlines())) <= 80
    lines = {tuple(line.split()[:2]): line for line in text.splitlines() if len(line.split()) > 2}
    assert lines[("2", "adversary_0")].split()[-3:] == ["2/3", "(1/3)", "-2.23"]
    assert lines[("2", "agent_0")].split()[-4:] == ["0.006", "2/3", "(1/3)", "-8.50"]
    assert lines[("1", "agent_0")].split()[-2:] == ["n/a", "-7.50"]  # MADDPG has no bound
    assert lines[("2", "agent_0")].split()[2] == "0.0056"  # the mean vor, its CI under it
    # the good team's return falls from -7.5 to -8.5 against run 1: a cost of 13.3%
    assert "+13.3%" in text and str(runs[0].parent) in "".join(text.split())  # the title may wrap


def test_compare_takes_relative_and_absolute_paths_together(runs, monkeypatch):
    monkeypatch.chdir(runs[0].parent.parent)
    console = Console(width=80, record=True, file=io.StringIO())
    print_compare(compared_runs([Path(runs[0].parent.name) / "maddpg", runs[1]]), console)
    text = console.export_text()
    assert f"runs in {runs[0].parent.name};" in text and " maddpg " in text and " rc " in text


def test_compare_writes_csv_and_markdown(runs, tmp_path, capsys):
    out_csv, out_md = tmp_path / "c.csv", tmp_path / "c.md"
    assert main(["compare", *map(str, runs), "--csv", str(out_csv), "--md", str(out_md)]) == 0
    assert f"wrote {out_csv}" in capsys.readouterr().out
    rows = list(csv.DictReader(out_csv.open()))
    assert [(r["run"], r["agent"]) for r in rows] == [(str(p), a) for p in runs for a in AGENTS]
    good = rows[3]
    assert (good["delta"], good["within"], good["within_95"], good["bound_on"]) == ("0.006", "2", "1", "vor")
    assert float(good["vor"]) == pytest.approx(np.mean([0.004, 0.007, 0.0059]))
    assert float(good["good_team_return"]) == pytest.approx(-8.5)
    assert rows[1]["delta"] == rows[1]["within"] == rows[1]["vor_critic"] == ""
    md = out_md.read_text()
    assert f"| 2 | {runs[1]} | rc-maddpg | 3 |" in md and "| 2 | agent_0 | 0.0056 [" in md and "| 2/3 (1/3) |" in md
    # the files are new ones: an existing one is refused before anything is printed
    assert main(["compare", str(runs[0]), "--md", str(out_md)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("riskmarl: error:") and err.count("\n") == 1 and "exists" in err


def test_compare_reads_the_bound_on_cvar(tmp_path):
    """A CVaR bound is met above delta: its column is cvar_total, its verdicts eval.json's."""
    run = write_eval(tmp_path / "cvar", **RC, seeds=[0, 1, 2], delta=[-2.0, -10.0], algo="rc-maddpg", risk="cvar",
                     cvar_total=[[-1.9, -9.0], [-2.1, -9.5], [-1.95, -11.0]])
    console = Console(width=80, record=True, file=io.StringIO())
    print_compare(compared_runs([run]), console)
    text = console.export_text()
    assert "cvar_total" in text and "rc-maddpg (cvar)" in text
    good = next(line for line in text.splitlines() if line.split()[:2] == ["1", "agent_0"])
    assert good.split()[2:] == ["0.0056", "-9.83", "-10", "2/3", "(2/3)", "-8.50"]


def test_compare_expands_a_reproduction_into_its_stages(tmp_path):
    repro = _reproduction(tmp_path / "repro", seed=0, seeds=3)
    assert [r.path.relative_to(repro).as_posix() for r in compared_runs([repro])] == ["1v1/maddpg",
                                                                                      "1v1/rc-maddpg-literal"]


@pytest.mark.parametrize("args, says", [
    (["compare"], "at least one RUN"),
    (["compare", "{tmp}/missing"], "is not an evaluated run"),
    (["pool", "{tmp}/out"], "at least one REPRO"),
    (["pool", "{tmp}/out", "{tmp}/maddpg"], "is not a reproduction"),
    (["keep", "{tmp}/missing", "{tmp}/kept"], "is not a folder"),
    (["keep", "{tmp}/empty", "{tmp}/kept"], "holds no evaluated results"),
    (["keep", "{tmp}/maddpg", "{tmp}/maddpg"], "exists"),
    (["keep", "{tmp}", "{tmp}/kept"], "inside"),
])
def test_bad_input_exits_2_with_one_line(runs, tmp_path, capsys, args, says):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "params.npz").write_bytes(b"")
    assert main([a.format(tmp=tmp_path) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("riskmarl: error:") and err.count("\n") == 1 and says in err, err
    assert not (tmp_path / "kept").exists() and not (tmp_path / "out").exists()
    assert not list(tmp_path.glob(".*.tmp"))


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_keep_copies_the_results_and_leaves_the_rest(tmp_path, capsys):
    run = write_eval(tmp_path / "runs/rc", **RC, seeds=[0, 1, 2], delta=DELTA, algo="rc-maddpg")
    for name in ("config.json", "metrics.csv", "plots/learning.png"):
        (run / name).parent.mkdir(exist_ok=True)
        (run / name).write_text(name)
    for name in ("params.npz", "checkpoint.npz", "eval_returns.npz", ".jax_cache/x.json"):
        (run / name).parent.mkdir(exist_ok=True)
        (run / name).write_bytes(b"big")
    unfinished = run / "more/seeds_3-3"  # a job not yet evaluated: none of it
    unfinished.mkdir(parents=True)
    (unfinished / "config.json").write_text("{}")
    (unfinished / "metrics.csv").write_text("")
    dest = tmp_path / "results/kept"
    assert main(["keep", str(run), str(dest)]) == 0
    assert "kept 4 files" in capsys.readouterr().out
    expected = {k: v for k, v in _tree(run).items() if k in ("eval.json", "config.json", "metrics.csv",
                                                             "plots/learning.png")}
    assert _tree(dest) == expected
    assert [p.as_posix() for p in kept_files(run)] == sorted(expected)
    assert not list(dest.parent.glob(".*.tmp"))
    assert main(["keep", str(run), str(dest)]) == 2  # never into an existing folder
    assert "exists" in capsys.readouterr().err and _tree(dest) == expected


def test_keep_leaves_nothing_where_the_copy_fails(runs, tmp_path, monkeypatch):
    import shutil

    def broken(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(shutil, "copy2", broken)
    with pytest.raises(OSError):
        main(["keep", str(runs[1]), str(tmp_path / "kept")])
    assert not (tmp_path / "kept").exists() and not list(tmp_path.glob(".kept.*"))


def _reproduction(out: Path, seed: int, seeds: int, delta_from: Path | None = None, method: str = "literal"):
    """A finished tiny reproduction of (1,1) at seeds seed..seed+seeds-1, made by hand: protocol.json,
    delta.json (half of its own MADDPG's mean vor, or ``delta_from``'s) and its stages' eval.json."""
    given = {"seed": seed, "seeds": seeds, "methods": (method,)}
    record = {"preset": "tiny", "delta_from": None if delta_from is None else str(delta_from),
              "overrides": given, "settings": resolve("tiny", given).to_json()}
    out.mkdir(parents=True)
    (out / "protocol.json").write_text(json.dumps(record))
    span = range(seed, seed + seeds)
    rng = np.random.default_rng(seed)
    maddpg = {k: np.asarray(v)[rng.integers(0, 3, seeds)] for k, v in MADDPG.items()}
    write_eval(out / "1v1/maddpg", **maddpg, seeds=span)
    delta = (json.loads((delta_from / "1v1/delta.json").read_text())["delta"] if delta_from
             else (0.5 * maddpg["vor"].mean(axis=0)).tolist())
    (out / "1v1/delta.json").write_text(json.dumps({"delta": delta}))
    rc = {k: np.asarray(v)[rng.integers(0, 3, seeds)] for k, v in RC.items()}
    write_eval(out / f"1v1/rc-maddpg-{method}", **rc, seeds=span, delta=delta, algo="rc-maddpg")
    return out


def test_pool_joins_the_seeds_of_one_protocol(tmp_path, capsys):
    first = _reproduction(tmp_path / "runs/a/method", seed=0, seeds=2)
    more = _reproduction(tmp_path / "runs/b/method", seed=2, seeds=3, delta_from=first)
    out = tmp_path / "results/pooled"
    assert main(["pool", str(out), str(first), str(more)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["method", "method-2-4", "table1.csv", "table1.md"]
    assert _tree(out / "method-2-4").items() >= _tree(more).items()
    rows = list(csv.DictReader((out / "table1.csv").open()))
    assert [(r["reproduction"], r["seeds"]) for r in rows] == [("method", "5")]
    vor = [json.loads((p / "1v1/rc-maddpg-literal/eval.json").read_text())["per_seed"]["vor"] for p in (first, more)]
    assert float(rows[0]["con_vor_good"]) == pytest.approx(np.asarray(vor[0] + vor[1])[:, 1].mean())
    assert "seeds 0-4 from `method`, `method-2-4`" in (out / "table1.md").read_text()
    assert f"wrote {out / 'table1.md'}" in capsys.readouterr().out
    # what the pool holds is what riskmarl report rebuilds
    table = (out / "table1.md").read_text()
    assert main(["report", str(out)]) == 0 and (out / "table1.md").read_text() == table


def test_pool_refuses_overlapping_seeds_before_writing(tmp_path, capsys):
    first = _reproduction(tmp_path / "a/method", seed=0, seeds=2)
    more = _reproduction(tmp_path / "b/method", seed=1, seeds=2, delta_from=first)
    out = tmp_path / "pooled"
    assert main(["pool", str(out), str(first), str(more)]) == 2
    err = capsys.readouterr().err
    assert "overlapping seeds" in err and str(out) in err and ".tmp" not in err and err.count("\n") == 1
    assert not out.exists() and not list(tmp_path.glob(".pooled.*"))


def test_compare_keeps_every_cell_of_wide_figures_within_80_columns(tmp_path):
    """Predator-Prey's figures (vor in the tens, CVaR bounds of two digits): every column, the
    last one whole, within 80 columns (the header "within (95%)" takes two lines)."""
    vor = [[70.1234, 48.5586], [89.1924, 71.9642], [49.8093, 89.8591]]
    run = write_eval(tmp_path / "tag", vor=vor, returns=[[23.58, -29.21], [15.36, -36.82], [31.06, -19.74]],
                     seeds=[0, 1, 2], delta=[5.7204, -30.8691], algo="rc-maddpg", risk="cvar",
                     cvar_total=[[0.0, -52.22], [0.0, -63.82], [0.0, -41.00]])
    console = Console(width=80, record=True, file=io.StringIO())
    print_compare(compared_runs([write_eval(tmp_path / "maddpg", vor=vor, returns=[[1.0, -2.0]] * 3, seeds=[0, 1, 2]),
                                 run]), console)
    text = console.export_text()
    assert max(map(len, text.splitlines())) <= 80
    good = next(line for line in text.splitlines() if line.split()[:2] == ["2", "agent_0"])
    assert good.split()[-5:] == ["-52.35", "-30.87", "0/3", "(0/3)", "-28.59"], good
