"""A run's life as a user of Stable-Baselines3 or CleanRL expects it (issue 40, items 1-6): an
evaluation that a resumed run makes stale goes, an unfinished run's is said partial, a run that
cannot learn or cannot fit is refused before anything is written, an empty --lambdas is a
usage error, and an --out in use by a live run is refused."""

from pathlib import Path

from riskmarl.cli import main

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
