"""The trainer: it learns, it is deterministic, it survives SIGKILL, it refuses bad input."""

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl.experiments.files import read_meta
from riskmarl.cli import main
from riskmarl.algos import Config, Trainer

TINY = dict(episodes=80, buffer_size=4000, warmup=500, batch_size=64, hidden=16)


# XLA's cheapest compile: the tiny runs here cost far more to compile than to run
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}


def _train_in_memory(cfg: Config, fast_compile: bool = False):
    tr = Trainer(cfg)
    runs = jax.vmap(tr.init)(jnp.arange(cfg.seeds) + cfg.seed)
    step = jax.jit(tr.train_chunk, static_argnums=2, compiler_options=FAST_COMPILE if fast_compile else None)
    return tr, step(runs, jnp.int32(0), tr.total_rounds)


def test_learns_to_beat_a_random_policy():
    """1v1 classic, short: the good agent ends far closer to its goal than the untrained policy."""
    cfg = Config(episodes=600, buffer_size=20000, batch_size=256, warmup=2500, train_every=25, seeds=1)
    _, (_, _, out) = _train_in_memory(cfg)
    ret = np.asarray(out["return_sum"])[:, 0, :] / np.maximum(np.asarray(out["episodes"])[:, 0], 1)[:, None]
    good = ret[:, 1]
    before, after = good[:100].mean(), good[-100:].mean()  # 100 rounds = 100 episodes at train_every 25
    assert before < -20, before  # an untrained (random) policy wanders off the goal
    assert after > before + 10, (before, after)


def test_same_seed_gives_bitwise_identical_parameters():
    cfg = Config(**TINY, seeds=2, algo="rc-maddpg", delta=(0.1,))
    (_, (a, _, _)), (_, (b, _, _)) = _train_in_memory(cfg, True), _train_in_memory(cfg, True)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # and different seeds differ
    leaves = jax.tree_util.tree_leaves(a.actors)
    assert not np.array_equal(np.asarray(leaves[0][0]), np.asarray(leaves[0][1]))


def _cli(*args):
    return [sys.executable, "-m", "riskmarl.cli", *map(str, args)]


KILL_ARGS = ["train", "--episodes", "1600", "--buffer-size", "6000", "--warmup", "1000", "--batch-size", "512",
             "--hidden", "32", "--seeds", "2", "--algo", "rc-maddpg", "--delta", "0.2", "--chunk-episodes", "80",
             "--checkpoint-minutes", "0", "--quiet"]


def _leaves(path: Path) -> list[np.ndarray]:
    with np.load(path) as d:
        return [d[k] for k in sorted(d.files) if k.startswith("leaf_")]


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    full = tmp_path / "full"
    subprocess.run(_cli(*KILL_ARGS, "--out", full), check=True, env=env, capture_output=True)

    cut = tmp_path / "cut"
    proc = subprocess.Popen(_cli(*KILL_ARGS, "--out", cut), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        metrics = cut / "metrics.csv"
        if (cut / "checkpoint.npz").exists() and metrics.exists() and len(metrics.read_text().splitlines()) > 1 + 2 * 2 * 3:
            break
        time.sleep(0.005)
    assert proc.poll() is None, "training finished before it could be killed; make the run longer"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = read_meta(cut / "checkpoint.npz")["frame"]
    assert 0 < killed_at < 1600 * 25

    subprocess.run(_cli(*KILL_ARGS, "--out", cut, "--resume"), check=True, env=env, capture_output=True)
    a, b = _leaves(full / "checkpoint.npz"), _leaves(cut / "checkpoint.npz")
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert (full / "metrics.csv").read_text() == (cut / "metrics.csv").read_text()


def _snapshot(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r"
    args = ["train", "--episodes", "40", "--buffer-size", "2000", "--warmup", "400", "--batch-size", "32",
            "--hidden", "16", "--chunk-episodes", "20", "--quiet", "--out", str(out)]
    assert main(args) == 0
    return out, args


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--seeds", "0"], "--seeds must be an integer >= 1"),
        (["--adversaries", "0"], "--adversaries must be an integer >= 1"),
        (["--algo", "rc-maddpg", "--delta", "-0.5"], "--delta must be >= 0"),
        (["--algo", "rc-maddpg", "--delta", "0.1", "0.2", "0.3"], "--delta needs 1 value or 2"),
        (["--algo", "rc-maddpg"], "--delta needs 1 value or 2"),
        (["--algo", "rc-maddpg", "--delta", "0.1", "--lambda-max", "0"], "--lambda-max must be > 0"),
        (["--episodes", "7"], "must be a multiple of --train-every"),
        (["--task", "physical-deception", "--adversaries", "2"], "physical-deception has exactly 1 adversary"),
        (["--obstacles", "3"], "--obstacles is only used with --task predator-prey"),
    ],
)
def test_bad_values_exit_2_with_a_message(tmp_path, capsys, extra, message):
    out = tmp_path / "new"
    assert main(["train", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_a_config_json_read_back_is_validated(tmp_path, trained_run, capsys):
    """A config.json edited by hand (a typo in a choice field) is refused on --resume and by
    evaluate with one message, exit 2, nothing changed."""
    import json

    out, args = trained_run
    edited = tmp_path / "edited"
    edited.mkdir()
    for name in ("config.json", "metrics.csv", "checkpoint.npz"):
        (edited / name).write_bytes((out / name).read_bytes())
    saved = json.loads((edited / "config.json").read_text())
    saved["config"]["clip_mode"] = "per_variable"
    (edited / "config.json").write_text(json.dumps(saved))
    before = _snapshot(edited)
    assert main(["evaluate", str(edited)]) == 2
    err = capsys.readouterr().err
    assert "config.json is invalid: unknown --clip-mode 'per_variable'" in err and "Traceback" not in err
    assert main(args[:-1] + [str(edited), "--resume"]) == 2
    assert "per_variable" in capsys.readouterr().err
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


def test_unknown_option_exits_2(tmp_path):
    r = subprocess.run(_cli("train", "--out", tmp_path / "x", "--bogus", "1"), capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--bogus" in (r.stderr + r.stdout)
    assert not (tmp_path / "x").exists()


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
    assert main(args[:-1] + [str(broken), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err

    (broken / "checkpoint.npz").write_bytes((out / "checkpoint.npz").read_bytes()[:5000])
    before = _snapshot(broken)
    assert main(args[:-1] + [str(broken), "--resume"]) == 2
    assert "corrupt" in capsys.readouterr().err
    assert _snapshot(broken) == before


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
    assert main(["render", str(out), "--out", str(gif)]) == 2  # never overwrites
    assert main(["evaluate", str(out), "--episodes", "20", "--start-states", "4", "--rollouts", "4",
                 "--continuing-steps", "30"]) == 0
    import json

    summary = json.loads((out / "eval.json").read_text())
    assert summary["agents"] == ["adversary_0", "agent_0"] and "vor" in summary["mean_ci"]
    assert main(["evaluate", str(out)]) == 2  # eval.json exists: refused without --force
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize("constraint", ["target", "actor"])
def test_finite_horizon_option_trains(constraint):
    """--no-bootstrap-at-time-limit --critic-sees-time: the critics get t/25, losses stay finite."""
    cfg = Config(**{**TINY, "episodes": 40}, algo="rc-maddpg", delta=(0.1,), constraint=constraint,
                 critic_sees_time=True, bootstrap_at_time_limit=False)
    tr, (_, _, out) = _train_in_memory(cfg, fast_compile=True)
    assert tr.critic_in == sum(tr.env.obs_dims) + 2 * 5 + 1
    assert np.asarray(out["updated"]).any()
    for name in ("q_loss", "moment_loss", "actor_loss"):
        assert np.isfinite(np.asarray(out[name])).all(), name
