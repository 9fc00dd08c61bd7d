"""The trainer: it learns, it is deterministic, it stops cleanly on signals and survives SIGKILL, it refuses bad input."""

import contextlib
import dataclasses
import hashlib
import io
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl.experiments.files import read_meta, write_json
from riskmarl.experiments.run import config_from_dict, config_to_dict, train_seconds
from riskmarl.cli import main
from riskmarl.algos import Config, Trainer
from riskmarl.errors import CheckpointError
from riskmarl.options import TrainConfig

TINY = dict(episodes=80, buffer_size=4000, warmup=500, batch_size=64, hidden=16)


# XLA's cheapest compile: the tiny runs here cost far more to compile than to run
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}


def _train_in_memory(cfg: Config, fast_compile: bool = False):
    tr = Trainer(cfg)
    runs = jax.vmap(tr.init)(jnp.arange(cfg.seeds) + cfg.seed)
    step = jax.jit(tr.train_chunk, static_argnums=2, compiler_options=FAST_COMPILE if fast_compile else None)
    return tr, step(runs, jnp.int32(0), tr.total_rounds)


def test_learns_to_beat_a_random_policy():
    """1v1 classic, short: the good agent ends far closer to its goal than the untrained policy;
    its own noise scale stays exactly 1 (MADDPG's policy: no gradient reaches it)."""
    cfg = Config(episodes=600, buffer_size=20000, batch_size=256, warmup=2500, train_every=25, seeds=1)
    _, (runs, _, out) = _train_in_memory(cfg)
    assert all(float(a["noise"][0]) == 1.0 for a in (*runs.actors, *runs.actors_target))
    ret = np.asarray(out["return_sum"])[:, 0, :] / np.maximum(np.asarray(out["episodes"])[:, 0], 1)[:, None]
    good = ret[:, 1]
    before, after = good[:100].mean(), good[-100:].mean()  # 100 rounds = 100 episodes at train_every 25
    assert before < -20, before  # an untrained (random) policy wanders off the goal
    assert after > before + 10, (before, after)


@pytest.mark.slow
def test_same_seed_gives_bitwise_identical_parameters():
    cfg = Config(**TINY, seeds=2, algo="rc-maddpg", delta=(0.1,))
    tr = Trainer(cfg)
    step = jax.jit(tr.train_chunk, static_argnums=2, compiler_options=FAST_COMPILE)
    # one program run twice from fresh initial states (a second Trainer would compile the same again)
    a, b = (step(jax.vmap(tr.init)(jnp.arange(cfg.seeds)), jnp.int32(0), tr.total_rounds)[0] for _ in range(2))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # and different seeds differ
    leaves = jax.tree_util.tree_leaves(a.actors)
    assert not np.array_equal(np.asarray(leaves[0][0]), np.asarray(leaves[0][1]))


def _cli(*args):
    return [sys.executable, "-m", "riskmarl.cli", *map(str, args)]


# 20 chunks of 1000 frames; the first is all warm-up (its losses are empty in metrics.csv); the
# buffer fills after 6 chunks, so a checkpoint holds part of it or all of it
SIGNAL_ARGS = ["train", "--episodes", "800", "--buffer-size", "6000", "--warmup", "2000", "--batch-size", "256",
               "--hidden", "32", "--seeds", "2", "--algo", "rc-maddpg", "--method", "literal", "--delta", "0.2",
               "--chunk-episodes", "40",
               "--checkpoint-minutes", "0", "--keep-checkpoint"]
TOTAL_FRAMES = 800 * 25


def _leaves(path: Path) -> list[np.ndarray]:
    with np.load(path) as d:
        return [d[k] for k in sorted(d.files) if k.startswith("leaf_")]


def _checkpoint_frame(run: Path) -> int:
    path = run / "checkpoint.npz"
    return read_meta(path)["frame"] if path.exists() else -1


def _start(out: Path, env: dict, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(_cli(*SIGNAL_ARGS, "--out", out, *extra), env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait(proc: subprocess.Popen, ready, what: str) -> None:
    deadline = time.monotonic() + 300
    while not ready():
        assert proc.poll() is None, f"training ended before {what}; make the run longer:\n{proc.stderr.read()}"
        assert time.monotonic() < deadline, f"no {what} in 300 s"
        time.sleep(0.005)


def _signal(proc: subprocess.Popen, signum: int) -> str:
    proc.send_signal(signum)
    return proc.communicate(timeout=300)[1]


@pytest.mark.slow
def test_signals_and_sigkill_then_resume_equal_uninterrupted(tmp_path):
    """Real processes, real signals. A run SIGKILLed before its first checkpoint (a temp file of
    a write cut short beside it) starts afresh under the same command. Another is stopped by
    SIGINT, which lets the chunk in flight finish and checkpoints it, resumed, SIGKILLed after a
    checkpoint with a checkpoint temp file left, and resumed to the end: each resume says where
    it starts, and the run ends bitwise equal to the first. (SIGTERM: test_reproduce.py.)"""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_DISABLE_MOST_OPTIMIZATIONS": "1",
           "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax_cache"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    full, cut = tmp_path / "full", tmp_path / "cut"

    proc = _start(full, env)
    _wait(proc, lambda: (full / "config.json").exists(), "config.json")
    proc.kill()
    proc.communicate()
    assert not (full / "checkpoint.npz").exists()
    (full / ".metrics.csv.k1ll3d.tmp").write_text("frame,epi")
    r = subprocess.run(_cli(*SIGNAL_ARGS, "--out", full), env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"{full} holds no checkpoint yet (stopped before its first one): starting it afresh" in r.stderr
    progress = [line for line in r.stderr.splitlines() if line.startswith("[train]")]
    assert progress[0].startswith("[train]  compiling the training program ...")
    assert "ETA" in progress[-1] and all(len(line) <= 80 for line in progress)
    assert not list(full.glob(".*.tmp"))

    proc = _start(cut, env, "--quiet")
    _wait(proc, lambda: (cut / "checkpoint.npz").exists(), "the first checkpoint")
    err = _signal(proc, signal.SIGINT)
    stopped_at = _checkpoint_frame(cut)
    assert proc.returncode == 130, err
    assert (f"riskmarl: SIGINT: training stopped; the checkpoint in {cut} is at episode {stopped_at // 25:,} of 800; "
            "continue with the same command plus --resume") in err
    with (cut / "metrics.csv").open() as f:
        assert int(f.readlines()[-1].split(",")[0]) == stopped_at  # the chunk in flight finished and was saved
    assert read_meta(cut / "checkpoint.npz")["replay_size"] == min(stopped_at, 6000)  # the filled part alone
    assert max(x.shape[1] for x in _leaves(cut / "checkpoint.npz") if x.ndim > 1) == min(stopped_at, 6000)
    assert 0 < stopped_at < TOTAL_FRAMES and not (cut / "params.npz").exists()
    seconds = [read_meta(cut / "checkpoint.npz")["train_seconds"]]  # the wall time kept over resumptions

    proc = _start(cut, env, "--quiet", "--resume")
    _wait(proc, lambda: _checkpoint_frame(cut) > stopped_at, "a checkpoint after resuming")
    proc.kill()
    err = proc.communicate()[1]
    assert f"resuming from episode {stopped_at // 25:,} of 800" in err
    killed_at = _checkpoint_frame(cut)
    assert killed_at < TOTAL_FRAMES
    seconds.append(read_meta(cut / "checkpoint.npz")["train_seconds"])
    (cut / ".checkpoint.npz.k1ll3d.tmp").write_bytes(b"PK\x03\x04 half a checkpoint")
    r = subprocess.run(_cli(*SIGNAL_ARGS, "--out", cut, "--quiet", "--resume"), env=env, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert f"resuming from episode {killed_at // 25:,} of 800" in r.stderr
    assert not list(cut.glob(".*.tmp"))
    seconds.append(train_seconds(cut))
    assert 0 < seconds[0] < seconds[1] < seconds[2], seconds
    for name in ("checkpoint.npz", "params.npz"):
        a, b = _leaves(full / name), _leaves(cut / name)
        assert len(a) == len(b)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    assert (full / "metrics.csv").read_text() == (cut / "metrics.csv").read_text()
    warmup, warm = [line.split(",") for line in (cut / "metrics.csv").read_text().splitlines()[1:6:4]]
    assert warmup[0] == "1000" and warmup[5:10] == ["", "", "", "", ""] and warmup[11] == ""  # no update yet
    assert warm[0] == "2000" and all(warm[5:12])  # each critic's loss under its own name


def _snapshot(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def restarted_run(tmp_path_factory):
    """A finished maddpg run (1 seed, 40 episodes), its command's arguments and what it said.
    It is made the way a run stopped before its first checkpoint goes on: --resume on a folder
    that holds only its config.json and the temp file of a write cut short starts it afresh."""
    out = tmp_path_factory.mktemp("run") / "r"
    args = ["train", "--episodes", "40", "--buffer-size", "2000", "--warmup", "400", "--batch-size", "32",
            "--hidden", "16", "--chunk-episodes", "20", "--quiet", "--out", str(out)]
    out.mkdir()
    cfg = Config(episodes=40, buffer_size=2000, warmup=400, batch_size=32, hidden=16)
    write_json(out / "config.json", {"config": config_to_dict(cfg), "run": {"chunk_episodes": 20}})
    (out / ".config.json.a1b2.tmp").write_text("{")
    said = io.StringIO()
    with contextlib.redirect_stderr(said):
        assert main(args + ["--resume"]) == 0
    return out, args, said.getvalue()


@pytest.fixture(scope="module")
def trained_run(restarted_run):
    return restarted_run[:2]


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--seeds", "0"], "--seeds must be an integer >= 1"),
        (["--adversaries", "0"], "--adversaries must be an integer >= 1"),
        (["--algo", "rc-maddpg", "--delta", "-0.5"], "--delta must be >= 0"),
        (["--algo", "rc-maddpg", "--delta", "0.1", "0.2", "0.3"], "--delta needs 1 value or 2"),
        (["--algo", "rc-maddpg"], "--delta needs 1 value or 2"),
        (["--algo", "rc-maddpg", "--delta", "0.1", "--lambda-max", "0"], "--lambda-max must be > 0"),
        (["--method", "choice"], "--method: only used with --algo rc-maddpg"),
        (["--margin", "0.1"], "--margin: only used with --algo rc-maddpg"),
        (["--episodes", "7"], "must be a multiple of --train-every"),
        (["--task", "physical-deception", "--adversaries", "2"], "physical-deception has exactly 1 adversary"),
        (["--obstacles", "3"], "--obstacles is only used with --task predator-prey"),
        (["--buffer-size", "50", "--warmup", "0"], "--buffer-size (50) must hold at least one round of --train-every"),
    ],
)
def test_bad_values_exit_2_with_a_message(tmp_path, capsys, extra, message):
    out = tmp_path / "new"
    assert main(["train", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "command,message",
    [
        (["render", "{run}", "--out", "/proc/x.gif"], "--out /proc/x.gif: cannot write in /proc"),
        (["render", "{run}", "--out", "{run}/config.json/episode.gif"], "{run}/config.json is not a folder"),
        (["render", "{run}", "--out", "{tmp}/missing/episode.gif"], "the folder {tmp}/missing does not exist"),
        (["render", "{run}", "--out", "{run}/metrics.csv"], "{run}/metrics.csv exists; choose another --out"),
        (["train", "--out", "{run}/config.json/run"], "{run}/config.json is not a folder"),
        (["train", "--out", "/proc/riskmarl/run"], "cannot write in /proc"),
        (["reproduce", "--preset", "tiny", "--out", "{run}/metrics.csv/repro"], "{run}/metrics.csv is not a folder"),
        (["demo", "--out", "/proc/demo"], "cannot write in /proc"),
        (["report", "{tmp}"], "is neither a reproduction (no protocol.json), nor a folder of reproductions, nor a training run"),
    ],
)
def test_unwritable_outputs_exit_2_before_the_work(trained_run, tmp_path, capsys, command, message):
    """Every output path a user gives is checked before the work starts: one line, exit 2,
    nothing made or changed."""
    out, _ = trained_run
    before = _snapshot(out), sorted(tmp_path.iterdir())
    fill = lambda text: text.format(run=out, tmp=tmp_path)  # noqa: E731
    assert main([fill(c) for c in command]) == 2
    err = capsys.readouterr().err
    assert fill(message) in err and len(err.strip().splitlines()) == 1
    assert (_snapshot(out), sorted(tmp_path.iterdir())) == before


def test_a_finished_run_keeps_small_files_with_the_users_mode(trained_run):
    """A finished run holds its configuration, metrics and params.npz (no replay buffer), each
    written with the mode the umask gives; metrics.csv leaves what maddpg has not empty."""
    out, _ = trained_run
    assert {p.name for p in out.iterdir()} - {"eval.json", "eval_returns.npz"} == {"config.json", "metrics.csv",
                                                                                 "params.npz"}
    umask = os.umask(0o022)
    os.umask(umask)
    for name in ("config.json", "metrics.csv", "params.npz"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~umask, name
    header, *rows = [line.split(",") for line in (out / "metrics.csv").read_text().splitlines()]
    empty = [header.index(c) for c in ("moment_loss", "penalised_loss", "lambda", "risk_s0", "delta")]
    assert rows and all(row[i] == "" for row in rows for i in empty)
    assert all(row[header.index("q_loss")] not in ("", "nan") for row in rows)


def test_report_of_a_training_run_draws_its_curves(trained_run, tmp_path, capsys):
    out, _ = trained_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    assert main(["report", str(copy)]) == 0
    png = copy / "plots" / "learning.png"
    assert f"wrote {png}" in capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_an_older_metrics_csv_reads_the_same(trained_run, tmp_path):
    """A metrics.csv whose estimate column is still named variance_s0 gives the same curves."""
    from riskmarl.experiments.plots import run_curves

    out, _ = trained_run
    new, old = tmp_path / "new", tmp_path / "old"
    for copy in (new, old):
        shutil.copytree(out, copy)
    header, *rows = (out / "metrics.csv").read_text().splitlines()
    column = header.split(",").index("risk_s0")
    rows = [",".join(f"{0.01 * k}" if j == column else c for j, c in enumerate(r.split(","))) for k, r in enumerate(rows)]
    (new / "metrics.csv").write_text("\n".join([header] + rows) + "\n")
    (old / "metrics.csv").write_text("\n".join([header.replace(",risk_s0,", ",variance_s0,")] + rows) + "\n")
    now, before = run_curves([new]), run_curves([old])
    assert np.isfinite(now["risk_s0"]).any()
    for name in ("return_mean", "lambda", "risk_s0", "delta"):
        np.testing.assert_array_equal(now[name], before[name])


def test_a_config_json_read_back_is_validated(tmp_path, trained_run, capsys):
    """A config.json edited by hand (a typo in a choice field) is refused on --resume and by
    evaluate with one message, exit 2, nothing changed."""
    import json

    out, args = trained_run
    edited = tmp_path / "edited"
    edited.mkdir()
    for name in ("config.json", "metrics.csv", "params.npz"):
        (edited / name).write_bytes((out / name).read_bytes())
    saved = json.loads((edited / "config.json").read_text())
    saved["config"]["variance_critic"] = "second_moment"
    (edited / "config.json").write_text(json.dumps(saved))
    before = _snapshot(edited)
    assert main(["evaluate", str(edited)]) == 2
    err = capsys.readouterr().err
    assert "config.json is invalid: unknown --variance-critic 'second_moment'" in err and "Traceback" not in err
    assert main(args[:-1] + [str(edited), "--resume"]) == 2
    assert "second_moment" in capsys.readouterr().err
    assert _snapshot(edited) == before


def test_a_bug_keeps_its_traceback(tmp_path, monkeypatch):
    """Only usage, configuration and checkpoint errors become exit 2: a ValueError from a bug
    propagates with its traceback."""
    from riskmarl.experiments import run

    def broken(*args, **kwargs):
        raise ValueError("a bug")

    monkeypatch.setattr(run, "train", broken)
    with pytest.raises(ValueError, match="a bug"):
        main(["train", "--out", str(tmp_path / "x"), "--quiet"])


def test_a_config_json_round_trips_and_an_older_lambda_init_reads_for_every_agent():
    cfg = Config(algo="rc-maddpg", method="choice", delta=(0.1, 0.2), lambda_init=(0.0, 30.0))
    saved = config_to_dict(cfg)
    assert saved["method"] == "choice" and saved["multiplier"] == "normalised"  # the method's values written out
    assert config_from_dict(saved) == cfg.resolved()
    old = saved | {"lambda_init": 2.5}  # written before it could be one per agent
    assert config_from_dict(old).lambda_init == (2.5,)
    assert list(config_from_dict(old).lambda_inits()) == [2.5, 2.5]


def test_a_config_json_from_before_the_methods_keeps_its_meaning():
    """0.2's config.json wrote every risk option out (the literal mechanism's were the defaults)
    and options removed since: it reads as the literal method with its own values, an option
    removed at the value it kept means what it meant, another value is refused."""
    literal = config_to_dict(Config(algo="rc-maddpg", method="literal", delta=(0.1,)))
    old = {k: v for k, v in literal.items() if k != "method"} | {
        "clip_mode": "per-variable", "other_actions": "replay", "critic_sees_time": False, "pid_kp": 1.0,
        "pid_ki": 1e-3, "pid_kd": 1.0, "pid_ema": 0.05, "pid_delay": 10, "margin": 0.25}
    cfg = config_from_dict(old)
    assert cfg.method == "literal" and cfg.constraint == "target" and cfg.margin == 0.25
    assert cfg == Config(algo="rc-maddpg", method="literal", delta=(0.1,), margin=0.25).resolved()
    maddpg = {k: v for k, v in old.items() if k not in ("delta",)} | {"algo": "maddpg", "delta": []}
    assert config_from_dict(maddpg) == Config()
    with pytest.raises(CheckpointError, match="clip_mode, an option removed in 0.3"):
        config_from_dict(old | {"clip_mode": "global"})


def test_unknown_option_exits_2(tmp_path):
    r = subprocess.run(_cli("train", "--out", tmp_path / "x", "--bogus", "1"), capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--bogus" in (r.stderr + r.stdout)
    assert not (tmp_path / "x").exists()


def test_help_into_a_closed_pipe_exits_without_a_traceback():
    """`riskmarl reproduce --help | head -1`: the reader leaves before the help is written."""
    p = subprocess.Popen(_cli("reproduce", "--help"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    p.stdout.close()  # long before the process has imported its modules and printed
    err = p.stderr.read()
    assert p.wait() == 1 and "Traceback" not in err and err == "", err


def test_a_parse_error_points_to_the_commands_help(tmp_path, capsys):
    for argv in (["--seeds", "x"], ["--bogus", "1"], ["--algo", "dqn"]):
        with pytest.raises(SystemExit) as e:
            main(["train", *argv, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "riskmarl train --help" in err and "Traceback" not in err, argv
    assert not (tmp_path / "x").exists()


def test_train_help_groups_every_config_field_in_plain_text(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--help"])
    assert e.value.code == 0
    text = " ".join(re.sub(r"[│╭╮╰╯─]", " ", capsys.readouterr().out).split())  # the words, without the boxes
    assert "Examples: riskmarl train --algo maddpg" in text
    for group in ("environment options", "MADDPG options", "risk options", "multiplier options"):
        assert group in text
    assert "``" not in text and "{None}" not in text and "(default: )" not in text
    assert "--delta [FLOAT [FLOAT ...]] The bound delta_i" in text and "(rc-maddpg needs it)" in text
    for field in dataclasses.fields(Config):
        assert re.search(f"--{field.name.replace('_', '-')}[ ,]", text), field.name
    assert TrainConfig().config() == Config()


def test_existing_out_without_resume_is_refused(trained_run, capsys):
    out, args = trained_run
    before = _snapshot(out)
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert _snapshot(out) == before


def test_resume_with_other_config_is_refused(trained_run, capsys):
    out, args = trained_run
    before = _snapshot(out)
    assert main(args + ["--resume", "--gamma", "0.9"]) == 2
    err = capsys.readouterr().err
    assert "different configuration" in err and "gamma" in err
    assert _snapshot(out) == before


def test_resume_of_finished_run_changes_nothing(trained_run):
    out, args = trained_run
    before = _snapshot(out)
    assert main(args + ["--resume"]) == 0
    assert _snapshot(out) == before


def test_resume_missing_or_corrupt_checkpoint(tmp_path, trained_run, capsys):
    out, args = trained_run
    assert main(args[:-1] + [str(tmp_path / "nothing"), "--resume"]) == 2
    assert "does not exist" in capsys.readouterr().err

    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("config.json", "metrics.csv"):
        (broken / name).write_bytes((out / name).read_bytes())
    (broken / "checkpoint.npz").write_bytes((out / "params.npz").read_bytes()[:5000])
    before = _snapshot(broken)
    assert main(args[:-1] + [str(broken), "--resume"]) == 2
    assert "corrupt" in capsys.readouterr().err
    assert _snapshot(broken) == before

    (broken / "notes.txt").write_text("mine")  # a folder that holds more than a run is never touched
    (broken / "checkpoint.npz").unlink()
    before = _snapshot(broken)
    assert main(args[:-1] + [str(broken), "--resume"]) == 2
    assert "is not a riskmarl run directory (it holds notes.txt)" in capsys.readouterr().err
    assert _snapshot(broken) == before


def test_resume_without_a_checkpoint_starts_afresh(restarted_run):
    """A run stopped before its first checkpoint (config.json and a cut-short temp file only):
    --resume starts it afresh, says so, and leaves no temp file."""
    out, _, said = restarted_run
    assert f"riskmarl: {out} holds no checkpoint yet (stopped before its first one): starting it afresh" in said
    assert {"config.json", "metrics.csv", "params.npz"} <= {p.name for p in out.iterdir()}
    assert not list(out.glob(".*.tmp"))


def test_nan_stops_training_and_keeps_last_good_checkpoint(tmp_path, capsys):
    out = tmp_path / "nan"
    # the first update (frame 1000, second chunk) blows up: the chunk before it is the last good one
    args = ["train", "--episodes", "400", "--buffer-size", "4000", "--warmup", "1000", "--batch-size", "32",
            "--hidden", "16", "--chunk-episodes", "20", "--checkpoint-minutes", "0", "--quiet",
            "--lr-critic", "1e30", "--grad-clip", "0", "--out", str(out)]
    assert main(args) == 3
    err = capsys.readouterr().err
    assert "NaN/inf in training: seed 0 at frame 1000 (episode 40)" in err
    assert "the last good checkpoint (frame 500) is kept" in err
    with np.load(out / "checkpoint.npz") as d:
        import json

        frame = json.loads(str(d["meta"]))["frame"]
        assert all(np.isfinite(d[k]).all() for k in d.files if k.startswith("leaf_") and d[k].dtype.kind == "f")
    assert frame == 500


def test_evaluate_and_render_a_trained_run(trained_run, tmp_path, capsys):
    out, _ = trained_run
    gif = tmp_path / "episode.gif"
    assert main(["render", str(out), "--out", str(gif)]) == 0
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 26
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(gif.stat().st_mode) == 0o666 & ~umask
    assert main(["render", str(out), "--out", str(gif)]) == 2  # never overwrites
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "20", "--start-states", "4", "--rollouts", "4",
                 "--continuing-steps", "30"]) == 0
    err = capsys.readouterr()
    assert "[evaluate]  vor: 4 start states x 4 rollouts per seed (3/3) ..." in err.err  # progress of each phase
    assert "1 seed(s): with fewer than 5 a bracket is about the range of the seeds' values" in err.out
    import json

    summary = json.loads((out / "eval.json").read_text())
    assert summary["agents"] == ["adversary_0", "agent_0"] and "vor" in summary["mean_ci"]
    assert main(["evaluate", str(out)]) == 2  # eval.json exists: refused without --force
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["literal", "choice"])
def test_finite_horizon_option_trains(method):
    """--no-bootstrap-at-time-limit: the return ends at step 25, losses stay finite."""
    cfg = Config(**{**TINY, "episodes": 40}, algo="rc-maddpg", method=method, delta=(0.1,),
                 bootstrap_at_time_limit=False)
    tr, (_, _, out) = _train_in_memory(cfg, fast_compile=True)
    assert np.asarray(out["updated"]).any()
    for name in ("q_loss", "moment_loss", "actor_loss"):
        assert np.isfinite(np.asarray(out[name])).all(), name
