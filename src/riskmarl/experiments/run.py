"""A training run on disk: chunked, checkpointed, resumable, watched for NaN.

Layout of a run directory::

    config.json      the Config and run settings (chunk size), written once
    checkpoint.npz   everything needed to continue (parameters, optimiser states, replay
                     buffer, RNG keys, counters) for all seeds; replaced atomically
    metrics.csv      one row per chunk, seed and agent (see METRIC_COLUMNS)

Chunks always cover the same rounds ([0, c), [c, 2c), ...), so a run that is killed
and resumed executes exactly the programs an uninterrupted run executes, and ends with
bitwise the same parameters.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import __version__
from riskmarl.algos import Config, RunState, Trainer
from riskmarl.algos.maddpg import CRITICS
from riskmarl.errors import CheckpointError, ConfigError, TrainingDiverged, UsageError
from riskmarl.experiments.files import load_pytree, save_pytree, write_json, write_text
from riskmarl.experiments.progress import ProgressReporter
from riskmarl.experiments.xla_options import training_compiler_options

METRIC_COLUMNS = [
    "frame", "episode", "seed", "agent", "return_mean", "q_loss", "moment_loss", "penalised_loss",
    "actor_loss", "q_mean", "lambda", "variance_s0", "delta",
]


def config_to_dict(cfg: Config) -> dict:
    d = dataclasses.asdict(cfg)
    d["delta"] = list(cfg.delta)
    return d


def config_from_dict(d: dict) -> Config:
    fields = {f.name for f in dataclasses.fields(Config)}
    unknown = set(d) - fields
    if unknown:
        raise CheckpointError(f"config.json has unknown fields: {', '.join(sorted(unknown))}")
    d = dict(d)
    d["delta"] = tuple(d.get("delta", ()))
    try:
        return Config(**d).validate()
    except ConfigError as e:  # the same checks as a command line's, on what was read back
        raise CheckpointError(f"config.json is invalid: {e}") from None


def config_diff(a: Config, b: Config) -> list[str]:
    da, db = config_to_dict(a), config_to_dict(b)
    return [f"{k}: saved {da[k]!r}, given {db[k]!r}" for k in da if da[k] != db[k]]


def read_run_config(out: Path) -> tuple[Config, dict]:
    path = Path(out) / "config.json"
    if not path.exists():
        raise CheckpointError(f"{out} is not a riskmarl run directory (no config.json)")
    try:
        saved = json.loads(path.read_text())
        return config_from_dict(saved["config"]), saved["run"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path} is corrupt ({type(e).__name__}: {e})") from None


def run_template(trainer: Trainer) -> tuple[RunState, Any]:
    """Shapes and dtypes of (runs, frame) for this configuration, without computing them."""
    seeds = jnp.arange(trainer.cfg.seeds) + trainer.cfg.seed
    return jax.eval_shape(lambda: (jax.vmap(trainer.init)(seeds), jnp.int32(0)))


def load_run(out: Path, trainer: Trainer | None = None):
    """(trainer, runs, frame) from a run directory's checkpoint."""
    out = Path(out)
    cfg, _ = read_run_config(out)
    trainer = trainer or Trainer(cfg)
    (runs, frame), meta = load_pytree(out / "checkpoint.npz", run_template(trainer))
    return trainer, jax.tree_util.tree_map(jnp.asarray, runs), int(frame)


def _chunk_rows(cfg: Config, trainer: Trainer, out: dict, frame_end: int) -> list[list]:
    """Aggregate one chunk's per-round outputs into metric rows (seed x agent)."""
    updated = np.asarray(out["updated"])
    ret = np.asarray(out["return_sum"]).sum(0) / np.maximum(np.asarray(out["episodes"]).sum(0), 1)[:, None]

    def over_updates(name):
        x = np.asarray(out[name], np.float64)
        return x[updated].mean(0) if updated.any() else np.full(x.shape[1:], np.nan)

    losses = [over_updates(f"{name}_loss") if f"{name}_loss" in out else None for name in CRITICS]  # (S, A)
    rows = []
    names = trainer.env.agent_names
    lam_last = np.asarray(out["lambda"])[-1]
    var_last = np.asarray(out["variance_s0"])[-1]
    for s in range(cfg.seeds):
        for i, name in enumerate(names):
            rows.append([
                frame_end, frame_end // trainer.T, cfg.seed + s, name, ret[s, i],
                *(math.nan if loss is None else loss[s, i] for loss in losses),
                over_updates("actor_loss")[s, i], over_updates("q_mean")[s, i],
                lam_last[s, i] if cfg.risk else math.nan, var_last[s, i] if cfg.risk else math.nan,
                float(trainer.delta[i]) if cfg.risk else math.nan,
            ])
    return rows


def _first_non_finite(out: dict) -> tuple[int, int] | None:
    """(round, seed) of the first NaN/inf in a loss, multiplier or estimate, else None."""
    bad = None
    for name in [f"{c}_loss" for c in CRITICS if f"{c}_loss" in out] + ["actor_loss", "q_mean", "lambda",
                                                                          "variance_s0", "return_sum"]:
        x = np.asarray(out[name])
        nf = ~np.isfinite(x.reshape(x.shape[0], x.shape[1], -1)).all(-1)  # (rounds, seeds)
        if nf.any():
            r, s = np.argwhere(nf)[0]
            if bad is None or (r, s) < bad:
                bad = (int(r), int(s))
    return bad


def _read_metrics(path: Path, upto_frame: int) -> list[list]:
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.reader(f))[1:]
    return [r for r in rows if int(r[0]) <= upto_frame]


def _write_metrics(path: Path, rows: list[list]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(METRIC_COLUMNS)
    w.writerows(rows)
    write_text(path, buf.getvalue())


def train(
    cfg: Config,
    out: Path,
    resume: bool = False,
    chunk_episodes: int = 400,
    checkpoint_seconds: float = 300.0,
    quiet: bool = False,
) -> Path:
    """Train ``cfg`` into ``out`` (or continue it with ``resume``); returns ``out``."""
    out = Path(out)
    try:
        trainer = Trainer(cfg)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    T = trainer.T
    if resume:
        if not out.exists():
            raise UsageError(f"--resume: {out} does not exist (nothing to resume)")
        saved, run_settings = read_run_config(out)
        diff = config_diff(saved, cfg)
        if diff:
            raise UsageError(f"--resume: {out} was trained with a different configuration:\n  " + "\n  ".join(diff))
        chunk_episodes = int(run_settings["chunk_episodes"])
        trainer, runs, frame = load_run(out, trainer)
    else:
        if out.exists():
            raise UsageError(f"{out} already exists; pass --resume to continue it, or choose another --out")
        _check_chunk(chunk_episodes, T, cfg.train_every)
        runs = jax.jit(jax.vmap(trainer.init))(jnp.arange(cfg.seeds) + cfg.seed)
        frame = 0
        out.mkdir(parents=True)
        write_json(out / "config.json", {
            "config": config_to_dict(cfg), "run": {"chunk_episodes": chunk_episodes},
            "riskmarl_version": __version__,
        })
    chunk_rounds = chunk_episodes * T // cfg.train_every
    total_frames = cfg.episodes * T
    metrics_path = out / "metrics.csv"
    rows = _read_metrics(metrics_path, frame)
    step = jax.jit(trainer.train_chunk, static_argnums=2, donate_argnums=0,
                   compiler_options=training_compiler_options())
    frame_j = jnp.int32(frame)

    progress = ProgressReporter(total_frames // T, cfg.seeds, T, quiet=quiet, start_episode=frame // T)
    last_ckpt = time.monotonic()
    ckpt_frame = frame
    with progress:
        while frame < total_frames:
            n = min(chunk_rounds, (total_frames - frame) // cfg.train_every)
            runs, frame_j, chunk_out = step(runs, frame_j, n)
            chunk_out = jax.device_get(chunk_out)
            bad = _first_non_finite(chunk_out)
            if bad is not None:
                r, s = bad
                at = int(chunk_out["frame"][r])
                raise TrainingDiverged(
                    f"NaN/inf in training: seed {cfg.seed + s} at frame {at} (episode {at // T}); "
                    f"training stopped, the last good checkpoint (frame {ckpt_frame}) is kept in {out}"
                )
            frame = int(frame_j)
            new_rows = _chunk_rows(cfg, trainer, chunk_out, frame)
            rows.extend(new_rows)
            progress.update(frame // T, _team_returns(cfg, new_rows))
            _write_metrics(metrics_path, rows)
            if frame >= total_frames or time.monotonic() - last_ckpt >= checkpoint_seconds:
                save_pytree(out / "checkpoint.npz", (runs, frame_j), {"frame": frame})
                last_ckpt, ckpt_frame = time.monotonic(), frame
    if not (out / "checkpoint.npz").exists():  # a resumed run that was already complete
        save_pytree(out / "checkpoint.npz", (runs, frame_j), {"frame": frame})
    return out


def _check_chunk(chunk_episodes: int, episode_steps: int, train_every: int) -> None:
    if chunk_episodes < 1 or (chunk_episodes * episode_steps) % train_every:
        raise UsageError(f"--chunk-episodes x {episode_steps} (the episode length) must be a positive multiple of "
                         f"--train-every ({train_every}), got {chunk_episodes}")


def _team_returns(cfg: Config, rows: list[list]) -> dict[str, float]:
    """Mean over seeds of each team's summed episode return, for the progress line."""
    adv = np.zeros(cfg.seeds)
    good = np.zeros(cfg.seeds)
    for r in rows:
        s = r[2] - cfg.seed
        (adv if str(r[3]).startswith("adversary") else good)[s] += r[4]
    return {"adversaries": float(adv.mean()), "good": float(good.mean())}
