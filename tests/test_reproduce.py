"""riskmarl reproduce / report on the tiny preset: end to end, resumable, strict about its
settings, and the Ray backend equal to the local one bit for bit.

One reproduction (2 seeds split into 2 jobs) is made once per module in a fresh process
and shared. Its processes compile with JAX's most expensive optimisations off
(about 3x faster to compile; both backends are compared under the same flags) and share
one persistent compilation cache, so equal programs compile once.
"""

import csv
import dataclasses
import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from riskmarl.algos import Config
from riskmarl.cli import main
from riskmarl.experiments.files import read_meta
from riskmarl.experiments.layout import Stage, read_eval, stages
from riskmarl.experiments.reproduce import plan_jobs, resolve, seed_bytes, split_seeds, stage_config, stage_jobs
from riskmarl.errors import UsageError

pytestmark = pytest.mark.xdist_group("reproduce")  # one worker: the module's runs share a fixture

MEMORY_GB = "1.1"  # one tiny seed per job (1 GiB per process + 64 MiB per seed): exercises the split and the merge
TINY = ["reproduce", "--preset", "tiny", "--memory-gb", MEMORY_GB]


@pytest.fixture(scope="module")
def jax_env(tmp_path_factory):
    return {"JAX_PLATFORMS": "cpu", "JAX_DISABLE_MOST_OPTIMIZATIONS": "1",
            "JAX_COMPILATION_CACHE_DIR": str(tmp_path_factory.mktemp("jax_cache"))}


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, jax_env):
    out = tmp_path_factory.mktemp("local") / "repro"
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "riskmarl.cli", *TINY, "--out", str(out)],
                       env={**os.environ, **jax_env}, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r.stdout, time.monotonic() - t


def _snapshot(out: Path) -> dict[str, str]:
    """sha256 of every file under out (the compilation cache aside)."""
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*")) if p.is_file() and ".jax_cache" not in p.parts}


def _leaves(path: Path) -> list[np.ndarray]:
    with np.load(path) as d:
        return [d[k] for k in sorted(d.files) if k.startswith("leaf_")]


def test_writes_table_plots_and_protocol(local_run):
    out, stdout, _ = local_run
    for name in ("protocol.json", "table1.md", "table1.csv", "plots/learning_1v1.png", "plots/reward_vs_vor.png",
                 "1v1/delta.json", "1v1/maddpg/eval.json", "1v1/rc-maddpg-literal/eval.json"):
        assert (out / name).is_file(), name
    protocol = json.loads((out / "protocol.json").read_text())
    assert protocol["preset"] == "tiny" and protocol["settings"]["seeds"] == 2
    assert protocol["jobs"] == {"1v1/maddpg": [[0, 0], [1, 1]], "1v1/rc-maddpg-literal": [[0, 0], [1, 1]]}
    for stage in ("maddpg", "rc-maddpg-literal"):
        for job in ("seeds_0-0", "seeds_1-1"):
            assert (out / "1v1" / stage / job / "params.npz").is_file()
            assert not (out / "1v1" / stage / job / "checkpoint.npz").exists()  # the replay buffer goes
    table = (out / "table1.md").read_text()
    assert "| 1,1 | literal |" in table and "0.653" in table  # ours beside the paper's
    # the wall time of each stage, its jobs' summed, and the machine
    for stage in ("maddpg", "rc-maddpg-literal"):
        walls = [read_eval(out / "1v1" / stage / job)[0]["wall"] for job in ("seeds_0-0", "seeds_1-1")]
        wall = read_eval(out / "1v1" / stage)[0]["wall"]
        assert all(w["train_seconds"] > 0 and w["eval_seconds"] > 0 for w in walls)
        assert wall["train_seconds"] == sum(w["train_seconds"] for w in walls) and wall["machine"] == walls[0]["machine"]
        assert "cores; jax" in wall["machine"]
        name = "MADDPG" if stage == "maddpg" else "RC-MADDPG literal"
        assert f"| 1,1 | {name} | {wall['train_seconds'] / 60:.1f} min | {wall['eval_seconds'] / 60:.1f} min |" in table
    for agent in ("adversary_0", "agent_0"):  # every agent's vor against its delta, adversaries too
        assert f"| 1,1 | literal | {agent} |" in table
        assert agent in stdout
    assert "Table 1" in stdout and "table1.md" in stdout  # the terminal gets the table and the paths
    rows = (out / "table1.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[0].startswith("scenario,N,M,constraint")


def test_merged_evaluation_is_the_jobs_evaluations(local_run):
    out, _, _ = local_run
    merged, raw = read_eval(out / "1v1" / "maddpg")
    parts = [read_eval(out / "1v1" / "maddpg" / f"seeds_{s}-{s}") for s in (0, 1)]
    assert merged["seeds"] == [0, 1]
    assert merged["per_seed"]["vor"] == [p[0]["per_seed"]["vor"][0] for p in parts]
    np.testing.assert_array_equal(raw["vor_returns"], np.concatenate([p[1]["vor_returns"] for p in parts]))


def test_summaries_merged_over_seeds_equal_the_summary_of_all_seeds(local_run):
    """merge_summaries (the report joining reproductions of other seeds) gives what summarising
    all the seeds' raw returns together gives: here the two one-seed jobs against their stage."""
    from riskmarl.experiments.layout import merge_summaries

    out, _, _ = local_run
    for stage in ("maddpg", "rc-maddpg-literal"):
        whole = read_eval(out / "1v1" / stage)[0]
        merged = merge_summaries([read_eval(out / "1v1" / stage / job)[0] for job in ("seeds_0-0", "seeds_1-1")])
        keys = ["seeds", "per_seed", "per_seed_team", "mean_ci", "agents", "team_members"]
        keys += ["delta", "satisfied", "satisfied_95", "satisfied_mean"] if stage != "maddpg" else []
        for k in keys:
            assert merged[k] == whole[k], k
        assert merged["settings"]["n_seeds"] == 2
        assert merged["wall"]["train_seconds"] == whole["wall"]["train_seconds"]


def test_deltas_are_half_the_maddpg_vor(local_run):
    out, _, _ = local_run
    maddpg, _ = read_eval(out / "1v1" / "maddpg")
    vor = [a["mean"] for a in maddpg["mean_ci"]["vor"]["agents"]]
    delta = json.loads((out / "1v1" / "delta.json").read_text())["delta"]
    assert delta == [0.5 * v for v in vor]
    for job in ("seeds_0-0", "seeds_1-1"):
        cfg = json.loads((out / "1v1" / "rc-maddpg-literal" / job / "config.json").read_text())["config"]
        assert cfg["delta"] == delta and cfg["algo"] == "rc-maddpg" and cfg["method"] == "literal"
    rc, _ = read_eval(out / "1v1" / "rc-maddpg-literal")
    assert rc["delta"] == delta


def test_rerun_skips_everything_and_changes_nothing(local_run, capsys):
    out, _, first = local_run
    before = _snapshot(out)
    t = time.monotonic()
    assert main([*TINY, "--out", str(out)]) == 0
    took = time.monotonic() - t
    assert _snapshot(out) == before
    assert "skipped" in capsys.readouterr().err
    assert took < min(20.0, first / 2), (took, first)


def test_report_rebuilds_identical_tables(local_run):
    out, _, _ = local_run
    saved = {name: (out / name).read_bytes() for name in ("table1.md", "table1.csv")}
    for name in saved:
        (out / name).unlink()
    for png in (out / "plots").glob("*.png"):
        png.unlink()
    assert main(["report", str(out)]) == 0
    assert {name: (out / name).read_bytes() for name in saved} == saved
    assert sorted(p.name for p in (out / "plots").glob("*.png")) == ["learning_1v1.png", "reward_vs_vor.png"]


@pytest.mark.slow
def test_sigkill_before_a_checkpoint_then_sigterm(jax_env, tmp_path):
    """Real processes, real signals: a job SIGKILLed before its first checkpoint, with temp files
    of writes cut short in its folder, is trained afresh by the rerun; SIGTERM then stops the rerun
    after its chunk in flight, with a checkpoint, and says how to go on."""
    out = tmp_path / "repro"
    job = out / "1v1" / "maddpg" / "seeds_0-0"
    cmd = [sys.executable, "-m", "riskmarl.cli", *TINY, "--episodes", "2000", "--quiet", "--out", str(out)]
    env = {**os.environ, **jax_env}  # tracing the training program, seconds long, follows config.json

    def wait_for(proc, path):
        deadline = time.monotonic() + 300
        while not path.exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.005)

    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_for(proc, job / "config.json")
    proc.kill()
    proc.communicate()
    assert not (job / "checkpoint.npz").exists()
    (job / ".metrics.csv.k1ll3d.tmp").write_text("frame,epi")
    (job / ".checkpoint.npz.k1ll3d.tmp").write_bytes(b"PK\x03\x04")

    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_for(proc, job / "checkpoint.npz")
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=300)[1]
    assert proc.returncode == 143, err
    assert f"{job} holds no checkpoint yet (stopped before its first one): starting it afresh" in err
    frame = read_meta(job / "checkpoint.npz")["frame"]
    assert 0 < frame < 2000 * 25
    assert (f"riskmarl: SIGTERM: training stopped; the checkpoint in {job} is at episode {frame // 25:,} of 2,000; "
            "rerun the same command to continue") in err
    assert not list(job.glob(".*.tmp"))


def test_other_settings_on_the_same_dir_are_refused(local_run, capsys):
    out, _, _ = local_run
    before = _snapshot(out)
    assert main([*TINY, "--out", str(out), "--seeds", "3"]) == 2
    err = capsys.readouterr().err
    assert "seeds: saved 2, this command gives 3" in err
    assert main(["reproduce", "--preset", "demo", "--out", str(out)]) == 2
    assert "preset" in capsys.readouterr().err
    assert main([*TINY, "--out", str(out), "--no-bootstrap-at-time-limit"]) == 2
    assert "bootstrap_at_time_limit" in capsys.readouterr().err
    assert _snapshot(out) == before


@pytest.fixture(scope="module")
def actor_run(local_run, jax_env, tmp_path_factory):
    """The actor mode against local_run's MADDPG (--maddpg-from), and its stderr."""
    ref, _, _ = local_run
    before = _snapshot(ref)
    out = tmp_path_factory.mktemp("actor") / "repro"
    r = subprocess.run([sys.executable, "-m", "riskmarl.cli", *TINY, "--out", str(out), "--methods", "choice",
                        "--maddpg-from", str(ref)], env={**os.environ, **jax_env}, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert _snapshot(ref) == before
    return out, r.stderr


def test_maddpg_from_copies_the_reference_and_refuses_other_runs(local_run, actor_run, tmp_path, capsys):
    """--maddpg-from: another method against the same MADDPG runs, copied, never retrained."""
    ref, _, _ = local_run
    before = _snapshot(ref)
    out, stderr = actor_run
    assert "copied from" in stderr and "1v1/maddpg/seeds_0-0] training" not in stderr
    for job in ("seeds_0-0", "seeds_1-1"):
        assert _snapshot(out / "1v1/maddpg" / job) == _snapshot(ref / "1v1/maddpg" / job)
    assert json.loads((out / "1v1/delta.json").read_text())["delta"] == json.loads(
        (ref / "1v1/delta.json").read_text())["delta"]
    assert (out / "1v1/rc-maddpg-choice/eval.json").is_file()
    # other MADDPG runs or another evaluation are refused, naming the difference
    for extra, says in ((["--episodes", "40"], "episodes: saved 60"), (["--eval-episodes", "4"], "episodes: saved 8"),
                        (["--seed", "1"], "seeds_2-2 is not a finished MADDPG job")):
        assert main([*TINY, "--out", str(tmp_path / "other" / extra[0]), *extra, "--maddpg-from", str(ref)]) == 2
        err = capsys.readouterr().err
        assert "--maddpg-from" in err and says in err, err
    assert main([*TINY, "--out", str(tmp_path / "none"), "--maddpg-from", str(tmp_path / "missing")]) == 2
    assert "not a reproduction" in capsys.readouterr().err
    assert not (tmp_path / "other/--seed/1v1").exists()  # nothing copied unless every job can be
    assert _snapshot(ref) == before


def test_a_reproduction_continues_from_its_kept_results(local_run, actor_run, jax_env, tmp_path, capsys):
    """Results kept without parameters or raw returns (riskmarl keep) are finished work:
    the same command on them retrains and changes nothing, and --maddpg-from takes MADDPG from them."""
    kept = tmp_path / "kept"
    assert main(["keep", str(local_run[0]), str(kept)]) == 0
    assert not list(kept.rglob("*.npz"))
    before = _snapshot(kept)
    assert main([*TINY, "--out", str(kept)]) == 0
    err = capsys.readouterr().err
    jobs = len(list(kept.glob("*/*/seeds_*")))
    assert "] training" not in err and "] evaluating" not in err and err.count("done, skipped") == jobs == 4, err
    assert _snapshot(kept) == before
    out = tmp_path / "actor"
    r = subprocess.run([sys.executable, "-m", "riskmarl.cli", *TINY, "--out", str(out), "--methods", "choice",
                        "--maddpg-from", str(kept)], env={**os.environ, **jax_env}, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "copied from" in r.stderr and "maddpg/seeds_0-0] training" not in r.stderr
    for stage in ("1v1/maddpg", "1v1/rc-maddpg-choice"):  # the same figures as against the full reference
        ours, theirs = (json.loads((d / stage / "eval.json").read_text()) for d in (out, actor_run[0]))
        assert {**ours, "wall": None} == {**theirs, "wall": None}
    assert _snapshot(kept) == before


def test_a_folder_of_reproductions_reports_them_in_one_table(local_run, actor_run, tmp_path, capsys):
    """riskmarl report on a folder of reproductions against the same MADDPG: one Table 1, from
    the kept results alone (eval.json, delta.json, config.json and metrics.csv; no raw returns,
    parameters or checkpoints)."""
    import shutil

    results = tmp_path / "results"
    for name, src in (("literal", local_run[0]), ("method", actor_run[0])):
        shutil.copytree(src, results / name, ignore=shutil.ignore_patterns("*.npz", ".jax_cache"))
    assert main(["report", str(results)]) == 0
    table = (results / "table1.md").read_text()
    for mode in ("literal: literal", "method: choice"):
        assert f"| 1,1 | {mode} |" in table
        for agent in ("adversary_0", "agent_0"):
            assert f"| 1,1 | {mode} | {agent} |" in table
    assert "`method`: preset `tiny` (overrides: methods=['choice'])" in table
    rows = list(csv.DictReader(io.StringIO((results / "table1.csv").read_text())))
    assert [(r["reproduction"], r["constraint"]) for r in rows] == [("literal", "literal"), ("method", "choice")]
    ours = list(csv.DictReader(io.StringIO((local_run[0] / "table1.csv").read_text())))[0]
    assert {k: v for k, v in rows[0].items() if k != "reproduction"} == {k: v for k, v in ours.items() if k != "reproduction"}
    assert (results / "method/plots/learning_1v1.png").is_file() and (results / "method/table1.md").is_file()
    # another MADDPG (other deltas) is refused
    delta = results / "method/1v1/delta.json"
    delta.write_text(delta.read_text().replace('"delta": [', '"delta": [1.0, '))
    saved = (results / "table1.md").read_text()
    assert main(["report", str(results)]) == 2
    assert "other deltas for 1v1" in capsys.readouterr().err
    assert (results / "table1.md").read_text() == saved
    assert main(["report", str(tmp_path / "empty")]) == 2


def test_other_seeds_take_the_first_seeds_deltas_and_the_report_joins_them(local_run, jax_env, tmp_path, capsys):
    """--delta-from: the same protocol at seed 2 with seeds 0-1's deltas; the report on a folder
    of both gives one row over the three seeds."""
    import shutil

    ref, _, _ = local_run
    more = tmp_path / "more"
    r = subprocess.run([sys.executable, "-m", "riskmarl.cli", *TINY, "--out", str(more), "--seed", "2", "--seeds", "1",
                        "--delta-from", str(ref)], env={**os.environ, **jax_env}, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    saved = json.loads((more / "1v1/delta.json").read_text())
    assert saved["delta"] == json.loads((ref / "1v1/delta.json").read_text())["delta"]
    assert saved["source"] == str(ref / "1v1/delta.json")
    assert read_eval(more / "1v1/maddpg")[0]["seeds"] == [2]  # its own MADDPG, for the table
    # a rerun must name the same source; another protocol or overlapping seeds are refused
    assert main([*TINY, "--out", str(more), "--seed", "2", "--seeds", "1"]) == 2
    assert "delta_from" in capsys.readouterr().err
    for extra, says in ((["--seed", "1"], "overlap"), (["--seed", "2", "--methods", "choice"], "another protocol")):
        assert main([*TINY, "--out", str(tmp_path / "x"), *extra, "--delta-from", str(ref)]) == 2
        assert says in capsys.readouterr().err
    assert not (tmp_path / "x").exists()

    results = tmp_path / "results"
    for name, src in (("paper", ref), ("paper-seed2", more)):
        shutil.copytree(src, results / name, ignore=shutil.ignore_patterns("*.npz", ".jax_cache"))
    assert main(["report", str(results)]) == 0
    rows = list(csv.DictReader(io.StringIO((results / "table1.csv").read_text())))
    assert [(r["reproduction"], r["seeds"]) for r in rows] == [("paper", "3")]
    vor = [read_eval(p / "1v1/rc-maddpg-literal")[0]["per_seed"]["vor"] for p in (ref, more)]
    good = np.asarray(vor[0] + vor[1])[:, 1]
    assert float(rows[0]["con_vor_good"]) == pytest.approx(good.mean(), rel=1e-12)
    table = (results / "table1.md").read_text()
    assert "seeds 0-2 from `paper`, `paper-seed2`, delta_i from the MADDPG of `paper`'s seeds 0-1 alone" in table
    assert "| 1,1 | paper: literal | agent_0 |" in table
    assert "/3 (" in table.split("| 1,1 | paper: literal | agent_0 |")[1].split("\n")[0]
    assert f"taken from `{ref}` (reproduce --delta-from)" in (results / "paper-seed2" / "table1.md").read_text()
    assert "--delta-from" not in (results / "paper" / "table1.md").read_text()


def test_the_report_reads_every_scenario(local_run, tmp_path):
    """Every scenario's rows, here one scenario listed twice (a tiny reproduction has one)."""
    import shutil

    from riskmarl.experiments.tables import collect

    out = tmp_path / "twice"
    shutil.copytree(local_run[0], out, ignore=shutil.ignore_patterns("*.npz", ".jax_cache"))
    record = json.loads((out / "protocol.json").read_text())
    record["settings"]["scenarios"] = [[1, 1], [1, 1]]
    (out / "protocol.json").write_text(json.dumps(record))
    for more in ((), (out,)):  # alone, and joined (the path --delta-from's reproductions take)
        rows = collect(out, more)[2]
        assert len(rows) == 2 and rows[0]["con_vor_good"] == rows[1]["con_vor_good"] is not None


def test_bad_input_exits_2_before_writing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "x"
    assert main([*TINY, "--out", str(out), "--scenarios", "1"]) == 2
    assert "N,M" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    assert main([*TINY, "--out", str(out), "--backend", "ray"]) == 2
    assert "pip install 'riskmarl[ray]'" in capsys.readouterr().err
    assert not out.exists()


def test_risk_overrides_reach_rc_maddpg_and_are_validated():
    demo = resolve("demo", {})
    assert demo.methods == ("noise",)
    rc = demo.config((1, 1), "rc-maddpg", "noise", (0.1,))
    assert (rc.constraint, rc.variance_estimate, rc.multiplier) == ("noise", "rollout", "normalised")
    paper = resolve("paper", {})
    assert paper.methods == ("noise", "literal")  # the method, and the paper's mechanism beside it
    literal = paper.config((1, 1), "rc-maddpg", "literal", (0.1,))
    assert (literal.constraint, literal.variance_estimate, literal.multiplier) == ("target", "critic", "gradient")
    changed = resolve("paper", {"methods": ("choice", "literal"), "actor_variance": "step", "variance_estimate": "critic",
                                "lr_lambda": 0.2})
    rc = changed.config((2, 1), "rc-maddpg", "choice", (0.1,))
    assert (rc.actor_variance, rc.variance_estimate, rc.lr_lambda) == ("step", "critic", 0.2)
    with pytest.raises(UsageError, match="--lr-lambda must be > 0"):
        resolve("paper", {"lr_lambda": -1.0})
    with pytest.raises(UsageError, match="--methods needs distinct methods of noise, choice, step, literal, cvar"):
        resolve("demo", {"methods": ("choice", "choice")})


def test_a_protocol_json_from_before_the_methods_keeps_its_meaning():
    """protocol.json before 0.3 named constraint modes on the paper's mechanism, with every
    other risk setting in its training: its stages keep their folders and their configurations."""
    from riskmarl.experiments.protocol import Protocol

    old = {"scenarios": [[1, 1]], "seeds": 2, "episodes": 60, "constraint": "both", "bootstrap_at_time_limit": True,
           "critic_sees_time": False, "training": {"actor_variance": "choice", "margin": 0.25},
           "lambda_init": [30.0, 0.0], "control": True}
    p = Protocol.from_json(old)
    assert [st.name for st in stages(p)] == ["maddpg", "rc-maddpg-target", "rc-maddpg-target-lambda0",
                                             "rc-maddpg-actor", "rc-maddpg-actor-lambda0"]
    target, actor = (p.config((1, 1), "rc-maddpg", m, (0.1,)) for m in ("target", "actor"))
    assert (target.constraint, target.multiplier, target.variance_critic, target.margin) == (
        "target", "gradient", "second-moment", 0.25)
    assert (actor.constraint, actor.actor_variance, actor.lambda_init) == ("actor", "choice", (30.0, 0.0))
    with pytest.raises(UsageError, match="critics that saw the time"):
        Protocol.from_json(old | {"critic_sees_time": True})


def test_control_and_first_seed():
    """The first method has a control with the multiplier held at 0 and otherwise its settings;
    --seed shifts every stage's seeds and job folders alike."""
    demo = resolve("demo", {"seed": 100})
    assert [st.name for st in stages(demo)] == ["maddpg", "rc-maddpg-noise", "rc-maddpg-noise-lambda0"]
    rc, ctrl = (stage_config(demo, (1, 1), st, (0.1,)) for st in stages(demo)[1:])
    assert (ctrl.multiplier, ctrl.lambda_init) == ("fixed", (0.0,)) and rc.multiplier == "normalised"
    assert dataclasses.replace(ctrl, multiplier=rc.multiplier, lambda_init=rc.lambda_init) == rc
    assert rc.seed == ctrl.seed == stage_config(demo, (1, 1), stages(demo)[0]).seed == 100
    record = {"jobs": {"1v1/rc-maddpg-noise-lambda0": [[0, 1], [2, 2]]}}
    jobs = stage_jobs(Path("/x"), record, demo, 60.0, (1, 1), stages(demo)[2], (0.1,))
    assert [Path(j.run_dir).name for j in jobs] == ["seeds_100-101", "seeds_102-102"]
    assert [(j.config["seed"], j.config["seeds"]) for j in jobs] == [(100, 2), (102, 1)]
    assert resolve("tiny", {}).control is False  # the tests' preset: seconds
    with pytest.raises(UsageError, match="--seed must be >= 0"):
        resolve("demo", {"seed": -1})


def test_the_learned_multipliers_start_per_team():
    """The choice method starts the adversaries' multipliers at 30 and the good agents' at 0, for
    any count (the demo's noise method every agent's at 0); held stages (the control, a
    frontier's points) hold their own values."""
    assert stage_config(resolve("demo", {}), (2, 1), stages(resolve("demo", {}))[1], (0.1,)).lambda_init == (0.0,)
    demo = resolve("demo", {"scenarios": ("2,1",), "methods": ("choice",)})
    rc, ctrl = (stage_config(demo, (2, 1), st, (0.1,)) for st in stages(demo)[1:])
    assert rc.lambda_init == (30.0, 30.0, 0.0) and ctrl.lambda_init == (0.0,)
    assert stage_config(resolve("paper", {}), (1, 2), Stage("rc-maddpg", "literal"), (0.1,)).lambda_init == (0.0,)
    same = resolve("demo", {"lambda_init": (5.0, 5.0), "methods": ("choice",)})
    assert stage_config(same, (1, 1), stages(same)[1], (0.1,)).lambda_init == (5.0,)
    with pytest.raises(UsageError, match="--lambda-init needs 2 values >= 0"):
        resolve("demo", {"lambda_init": (-1.0, 0.0)})
    # the multipliers' range is the method's own: 30 is out of [0, 10], 200 inside [0, 300]
    with pytest.raises(UsageError, match=r"--lambda-init must be in \[0, lambda-max=10.0\]"):
        resolve("demo", {"lambda_max": 10.0, "methods": ("choice",)})
    wide = resolve("demo", {"lambda_max": 400.0, "lambda_init": (200.0, 0.0), "schedule": "constant",
                            "multiplier_delay": 50, "methods": ("choice",)})
    cfg = stage_config(wide, (1, 1), stages(wide)[1], (0.1,))
    assert (cfg.lambda_max, cfg.lambda_init, cfg.schedule, cfg.multiplier_delay) == (400.0, (200.0, 0.0), "constant", 50)
    with pytest.raises(UsageError, match="--lambda-max must be > 0"):
        resolve("demo", {"lambda_max": -1.0})
    with pytest.raises(UsageError, match="--multiplier-delay must be >= 0"):
        resolve("demo", {"multiplier_delay": -1})


def test_maddpg_keeps_the_references_constant_steps_under_a_decaying_schedule():
    """MADDPG, the bound's reference, trains with constant steps whatever the protocol's
    schedule; RC-MADDPG and its control take the schedule."""
    p = resolve("demo", {"schedule": "decay", "decay_updates": 500})
    maddpg = stage_config(p, (1, 1), stages(p)[0])
    rc, control = (stage_config(p, (1, 1), st, (0.1,)) for st in stages(p)[1:])
    assert (maddpg.schedule, maddpg.decay_updates) == (None, Config.decay_updates)  # no risk part
    assert (rc.schedule, rc.decay_updates) == (control.schedule, control.decay_updates) == ("decay", 500)
    assert control.multiplier == "fixed" and rc.multiplier == "normalised"


def test_maddpg_is_the_same_reference_under_every_risk_setting():
    """Every protocol of the same scenarios, seeds, episodes and training trains the same MADDPG,
    whatever RC-MADDPG's settings: so one reproduction's MADDPG can serve another (--maddpg-from)."""
    scale = {"scenarios": ("2,1",), "seeds": 4, "episodes": 2000}
    demo, paper = resolve("demo", scale), resolve("paper", {**scale, "methods": ("literal",), "margin": 0.5})
    assert paper.training and demo.methods != paper.methods
    assert stage_config(demo, (2, 1), Stage("maddpg")) == stage_config(paper, (2, 1), Stage("maddpg")) == Config(
        adversaries=2, good=1, seeds=4, episodes=2000)


def test_a_frontier_held_for_one_team_holds_the_others_at_0():
    p = resolve("demo", {"frontier": (30.0,), "held_for": "good", "control": False})
    (point,) = [st for st in stages(p) if st.held is not None]
    cfg = stage_config(p, (2, 1), point, (0.1,))
    assert (cfg.multiplier, cfg.lambda_init) == ("fixed", (0.0, 0.0, 30.0))
    assert list(cfg.lambda_inits()) == [0.0, 0.0, 30.0]
    adv = stage_config(resolve("demo", {"frontier": (30.0,), "held_for": "adversaries"}), (1, 2), point, (0.1,))
    assert adv.lambda_init == (30.0, 0.0, 0.0)
    with pytest.raises(UsageError, match="--held-for must be all, adversaries or good"):
        resolve("demo", {"frontier": (30.0,), "held_for": "both"})


def test_a_protocol_json_from_before_seed_control_frontier_and_held_for_keeps_its_meaning():
    from riskmarl.experiments.protocol import Protocol

    p = resolve("demo", {"control": False, "hidden": 64, "decay_updates": 1000})
    old = p.to_json()
    assert not old["training"], "a setting at Config's default is not recorded"
    for k in ("seed", "control", "frontier", "held_for", "lambda_init"):
        del old[k]
    assert Protocol.from_json(old).to_json() == p.to_json()


def test_job_split_follows_the_memory_budget():
    assert split_seeds(30, 14) == [[0, 9], [10, 19], [20, 29]]
    assert split_seeds(30, 30) == [[0, 29]]
    assert split_seeds(2, 1) == [[0, 0], [1, 1]]
    paper = resolve("paper", {})
    cfg = paper.config((2, 2), "maddpg")
    # the replay buffer dominates: 1e6 transitions of (2+2+1 positions and velocities ... actions) floats
    assert 2 * 1_000_000 * 4 * (4 * 2 * 2 + 2 * 2 + 1 + 1 + 4 * 5) <= seed_bytes(cfg) < 2 * 300e6 + 2**27
    plan = plan_jobs(paper, 4 * 2**30)
    assert len(plan) == 4 * 4 and all(g[0][0] == 0 and g[-1][1] == 29 for g in plan.values())
    assert len(plan["2v2/maddpg"]) > len(plan["1v1/maddpg"]) > 1  # bigger scenario, smaller jobs


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # Ray starts its processes from this one
def test_ray_backend_equals_local_bit_for_bit(local_run, jax_env, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    from riskmarl.experiments.reproduce import reproduce

    out, _, _ = local_run
    ray_out = tmp_path / "ray"
    monkeypatch.setenv("RAY_worker_niceness", "0")  # Ray's default (15) starves its workers on a busy machine
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": jax_env})
    try:
        reproduce(ray_out, "tiny", backend="ray", memory_gb=float(MEMORY_GB), quiet=True)
    finally:
        ray.shutdown()
    for stage in ("maddpg", "rc-maddpg-literal"):
        for job in ("seeds_0-0", "seeds_1-1"):
            a, b = out / "1v1" / stage / job, ray_out / "1v1" / stage / job
            for x, y in zip(_leaves(a / "params.npz"), _leaves(b / "params.npz"), strict=True):
                np.testing.assert_array_equal(x, y)
            assert read_eval(a)[0]["per_seed"] == read_eval(b)[0]["per_seed"]
        assert read_eval(out / "1v1" / stage)[0]["mean_ci"] == read_eval(ray_out / "1v1" / stage)[0]["mean_ci"]
    results = lambda path: path.read_text().split("Wall time of each stage")[0]  # noqa: E731  (times differ)
    assert results(ray_out / "table1.md") == results(out / "table1.md")


def test_learning_curve_ticks_stay_short_at_the_papers_length(tmp_path, monkeypatch):
    """At 60,000 episodes the x ticks read 0 ... 60k: five-digit ticks ran into each other."""
    from riskmarl.experiments import plots

    figures = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: figures.append(fig) or path)
    plots._plot_curves([], 1, 1, 60_000, "ticks", tmp_path / "learning.png", risk_rows=False)
    fig = figures[0]
    fig.canvas.draw()
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels() if t.get_text()]
    assert "60k" in labels and max(map(len, labels)) <= 3, labels
