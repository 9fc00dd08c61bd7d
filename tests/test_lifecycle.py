"""A run's life as a user of Stable-Baselines3 or CleanRL expects it (issue 40, items 1-6): an
evaluation that a resumed run makes stale goes, an unfinished run's is said partial, a run that
cannot learn or cannot fit is refused before anything is written, an empty --lambdas is a
usage error, and an --out in use by a live run is refused."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from riskmarl.algos import Config
from riskmarl.cli import main
from riskmarl.experiments import run, stop
from riskmarl.experiments.files import folder_lock, write_json
from riskmarl.experiments.layout import LOCK
from riskmarl.experiments.run import config_to_dict, read_run_config

# a run of 1 seed that trains in seconds: 40 episodes = 1,000 frames, updates from frame 400
SMALL = ["--episodes", "40", "--buffer-size", "2000", "--warmup", "400", "--batch-size", "32", "--hidden", "16",
         "--chunk-episodes", "20", "--quiet"]


def _error(capsys) -> str:
    """What a refused command said: one line on stderr, no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_a_run_within_its_warmup_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["train", "--episodes", "500", "--out", str(out)]) == 2  # 12,500 frames < warm-up 25,600
    err = _error(capsys)
    assert "within --warmup (25,600 frames)" in err and "at least 1,024 episodes" in err, err
    assert not out.exists()


def test_an_empty_lambdas_is_a_usage_error(tmp_path, capsys):
    out = tmp_path / "f"
    assert main(["frontier", "--preset", "tiny", "--quiet", "--out", str(out), "--lambdas"]) == 2
    assert "--lambdas needs at least one value" in _error(capsys)
    assert not out.exists()


@pytest.mark.parametrize("extra,says", [
    (["--seeds", "100000"], "this run needs about"),
    (["--buffer-size", "2000000000", "--warmup", "100"], "this run needs about"),
    (["--buffer-size", "1000000000000"], "--buffer-size must be at most 2,147,483,647"),
    (["--episodes", "100000000"], "must be at most 2,147,483,647 frames"),
])
def test_a_run_that_cannot_fit_is_refused_leaving_nothing_behind(tmp_path, capsys, extra, says):
    out = tmp_path / "r"
    assert main(["train", "--out", str(out), *extra]) == 2
    err = _error(capsys)
    assert says in err, err
    if "needs about" in says:
        assert re.search(r"needs about [\d,.]+ GB of memory .* this machine has [\d,.]+ GB", err), err
    assert not out.exists()


def test_a_folder_where_nothing_was_trained_takes_another_configuration(tmp_path, capsys):
    """A crash after config.json (out of memory, before 0.4) left a folder that nothing trained
    in: a rerun with other options starts afresh instead of "trained with a different configuration"."""
    out = tmp_path / "r"
    out.mkdir()
    write_json(out / "config.json", {"config": config_to_dict(Config(seeds=100000)), "run": {"chunk_episodes": 400}})
    assert main(["train", *SMALL, "--out", str(out)]) == 0
    assert "starting it afresh" in capsys.readouterr().err
    assert read_run_config(out)[0].seeds == 1 and (out / "params.npz").exists()


EVAL = ["--episodes", "4", "--start-states", "2", "--rollouts", "2", "--continuing-steps", "25"]


@pytest.fixture
def stopped_run(tmp_path, monkeypatch):
    """A run stopped (as by Ctrl-C) after its first chunk: a checkpoint at episode 20 of 40, no params.npz."""
    out = tmp_path / "r"
    with monkeypatch.context() as m:
        m.setattr(stop, "requested", lambda: signal.SIGINT)
        assert main(["train", *SMALL, "--out", str(out)]) == 130
    assert (out / "checkpoint.npz").exists() and not (out / "params.npz").exists()
    return out


def test_evaluate_of_an_unfinished_run_needs_partial_and_says_so(stopped_run, capsys):
    capsys.readouterr()
    assert main(["evaluate", str(stopped_run), *EVAL]) == 2
    err = _error(capsys)
    assert f"{stopped_run} is unfinished: trained 20 of 40 episodes (50%)" in err and "--partial" in err, err
    assert not (stopped_run / "eval.json").exists()
    assert main(["evaluate", str(stopped_run), *EVAL, "--partial"]) == 0
    assert "evaluation (partial: 20 of 40 episodes)" in " ".join(capsys.readouterr().out.split())
    summary = json.loads((stopped_run / "eval.json").read_text())
    assert summary["partial"] is True and summary["trained_fraction"] == 0.5 and summary["trained_frames"] == 500


def test_resuming_a_run_removes_its_evaluation_of_the_checkpoint(stopped_run, capsys):
    assert main(["evaluate", str(stopped_run), *EVAL, "--partial"]) == 0
    capsys.readouterr()
    assert main(["train", *SMALL, "--out", str(stopped_run), "--resume"]) == 0
    err = capsys.readouterr().err
    assert ("removed eval.json and eval_returns.npz, the evaluation of the checkpoint at episode 20: stale once "
            "training goes on") in err, err
    assert main(["evaluate", str(stopped_run), *EVAL]) == 0  # no --force: the stale one is gone
    summary = json.loads((stopped_run / "eval.json").read_text())
    assert summary["trained_frames"] == 1000 and "partial" not in summary


def test_an_out_in_use_by_a_live_run_is_refused_and_a_killed_run_leaves_no_lock(tmp_path, capsys):
    """A second training into a running one's --out (or --resume of it) is refused with the
    holder's pid; SIGKILL releases the lock (flock), so the folder can be taken again."""
    out = tmp_path / "r"
    args = ["train", *SMALL, "--episodes", "40000", "--out", str(out)]  # runs far longer than this test
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen([sys.executable, "-m", "riskmarl.cli", *args], env=env, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not ((out / LOCK).exists() and (out / LOCK).read_text().strip()):
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no lock file in 120 s"
            time.sleep(0.01)
        for extra in ([], ["--resume"]):
            assert main([*args, *extra]) == 2
            assert f"{out} is in use by a running riskmarl (pid {proc.pid})" in _error(capsys)
    finally:
        proc.kill()
        proc.communicate()
    assert (out / LOCK).exists()  # left by the killed run, but no longer held
    with folder_lock(out, LOCK):
        assert (out / LOCK).read_text().strip() == str(os.getpid())
    assert not (out / LOCK).exists()


def test_a_reproduction_in_use_is_refused(tmp_path, capsys):
    out = tmp_path / "repro"
    with folder_lock(out, LOCK):  # as a running reproduce holds it
        assert main(["reproduce", "--preset", "tiny", "--quiet", "--out", str(out)]) == 2
        assert f"{out} is in use by a running riskmarl (pid {os.getpid()})" in _error(capsys)
        assert [p.name for p in out.iterdir()] == [LOCK]
    assert not out.exists()  # the folder made for the lock goes with it


def test_an_evaluation_made_while_the_run_trains_goes_when_it_finishes(tmp_path, monkeypatch, capsys):
    """evaluate --partial of a live run's checkpoint (another process) is stale once the run ends."""
    out = tmp_path / "r"
    real = run.write_metrics

    def and_evaluate(path, rows):  # after the first chunk, as that evaluate would
        real(path, rows)
        if not (path.parent / "params.npz").exists() and not (path.parent / "eval.json").exists() and len(rows) == 2:
            write_json(path.parent / "eval.json", {"trained_frames": 500, "partial": True})

    monkeypatch.setattr(run, "write_metrics", and_evaluate)
    assert main(["train", *SMALL, "--out", str(out)]) == 0
    assert "removed eval.json, the evaluation of the checkpoint at episode 20" in capsys.readouterr().err
    assert not (out / "eval.json").exists() and (out / "params.npz").exists()
