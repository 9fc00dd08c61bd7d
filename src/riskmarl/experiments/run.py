"""A training run on disk: chunked, checkpointed, resumable, watched for NaN, stopped cleanly by a signal.

Layout of a run directory (its names and files: :mod:`riskmarl.experiments.layout`)::

    config.json      the Config and run settings (chunk size), written once
    checkpoint.npz   everything needed to continue for all seeds (parameters, optimiser states,
                     the filled part of the replay buffer, RNG keys, counters); written after the
                     first chunk, then at most every ``checkpoint_seconds``, replaced atomically;
                     deleted when the run finishes unless ``keep_checkpoint``
    params.npz       written when the run finishes: its state without the replay buffer, which is
                     what evaluation and rendering read
    metrics.csv      one row per chunk, seed and agent (see layout.METRIC_COLUMNS); a cell is empty where
                     its figure does not exist (losses before the first update, risk columns of maddpg)

Chunks always cover the same rounds ([0, c), [c, 2c), ...), so a run that is killed
and resumed executes exactly the programs an uninterrupted run executes, and ends with
bitwise the same parameters. SIGINT or SIGTERM stops a run after its current chunk and a
checkpoint (:mod:`riskmarl.experiments.stop`); a directory that holds no checkpoint yet
starts again.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import math
import os
import platform
import signal
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import __version__
from riskmarl.algos import Algorithm, Config, RunState, make
from riskmarl.algos.config import METHOD_FIELDS
from riskmarl.algos.replay import replay_map_slots
from riskmarl.errors import CheckpointError, ConfigError, Interrupted, TrainingDiverged, UsageError
from riskmarl.experiments import stop
from riskmarl.atomic import TEMP_GLOB, remove_temp_files
from riskmarl.experiments.files import check_output_dir, folder_lock, load_pytree, read_meta, save_pytree, write_json
from riskmarl.experiments.layout import (
    CHECKPOINT, CONFIG, CRITICS, EVAL_JSON, EVAL_NPZ, LOCK, METRICS, PARAMS, read_metrics, write_metrics,
)
from riskmarl.experiments.progress import Progress
from riskmarl.experiments.xla_options import training_compiler_options



def config_to_dict(cfg: Config) -> dict:
    """config.json's ``config``: every field of the resolved Config (the method named and its values)."""
    d = dataclasses.asdict(cfg.resolved())
    d["delta"] = list(cfg.delta)
    d["lambda_init"] = None if d["lambda_init"] is None else list(d["lambda_init"])
    return d


# options removed in 0.3 (docs/history.md) at the one value they could keep: a run made before
# with it trained as now, one with another value cannot be read
REMOVED = {"clip_mode": "per-variable", "other_actions": "replay", "critic_sees_time": False, "pid_kp": None,
           "pid_ki": None, "pid_kd": None, "pid_ema": None, "pid_delay": None}


def config_from_dict(d: dict) -> Config:
    """The Config of a config.json, from this version or an earlier one (CHANGELOG, 0.3)."""
    d = dict(d)
    for name, kept in REMOVED.items():
        if name in d and d.pop(name) != kept and kept is not None:
            raise CheckpointError(f"config.json sets {name}, an option removed in 0.3 (last in commit f64251e), "
                                  f"to another value than {kept!r}")
    if "method" not in d:  # before 0.3 every risk option was written out, and MADDPG's meant nothing
        if d.get("algo") == "maddpg":
            d = {k: v for k, v in d.items() if k not in {f.name for f in METHOD_FIELDS}}
        else:
            d["method"] = "literal"
    fields = {f.name for f in dataclasses.fields(Config)}
    unknown = set(d) - fields
    if unknown:
        raise CheckpointError(f"config.json has unknown fields: {', '.join(sorted(unknown))}")
    d["delta"] = tuple(d.get("delta", ()))
    lam = d.get("lambda_init")  # a number in runs made before it could be one per agent
    d["lambda_init"] = None if lam is None else tuple(lam) if isinstance(lam, list) else (lam,)
    try:
        return Config(**d).validate()
    except ConfigError as e:  # the same checks as a command line's, on what was read back
        raise CheckpointError(f"config.json is invalid: {e}") from None


def config_diff(a: Config, b: Config) -> list[str]:
    da, db = config_to_dict(a), config_to_dict(b)
    return [f"{k}: saved {da[k]!r}, given {db[k]!r}" for k in da if da[k] != db[k]]


def read_run_config(out: Path) -> tuple[Config, dict]:
    path = Path(out) / CONFIG
    if not path.exists():
        raise CheckpointError(f"{out} is not a riskmarl run directory (no {CONFIG})")
    try:
        saved = json.loads(path.read_text())
        return config_from_dict(saved["config"]), saved["run"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path} is corrupt ({type(e).__name__}: {e})") from None


def run_template(trainer: Algorithm) -> tuple[RunState, Any]:
    """Shapes and dtypes of (runs, frame) for this configuration, without computing them."""
    seeds = jnp.arange(trainer.cfg.seeds) + trainer.cfg.seed
    return jax.eval_shape(lambda: (jax.vmap(trainer.init)(seeds), jnp.int32(0)))


# ---------------------------------------------------------------------- memory
# Memory model of one process (see seed_bytes), used by train to refuse a run that cannot fit and by
# reproduce to split seeds into jobs. Measured peak RSS, 1e6-transition buffers: 1.3 GiB for the
# whole 3-seed 1v1 demo (estimate 1.8), 1.7 GiB for 8 seeds of 2v2 MADDPG (4.1), 2.5 GiB for 2v2
# RC-MADDPG target (4.1): the estimate errs on the safe side.
PROCESS_BYTES = 1 << 30  # JAX runtime, compiled programs, what earlier jobs of the process leave behind
SEED_WORK_BYTES = 64 << 20  # a seed's batch activations, gradients and optimiser temporaries


def seed_bytes(cfg: Config) -> int:
    """Memory one seed of ``cfg`` needs: its whole run state (replay buffer: the compact
    states and actions times buffer_size; networks; optimiser states) twice, because a
    checkpoint copies it to the host, plus working memory."""
    one = run_template(make(dataclasses.replace(cfg, seed=0, seeds=1)))
    state = sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(one))
    return 2 * state + SEED_WORK_BYTES


def machine_memory_bytes() -> int:
    """This machine's physical memory (RAM)."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_fits(cfg: Config) -> None:
    """Raise UsageError, before anything is allocated or written, when the run's estimated memory
    exceeds this machine's: it would otherwise end in an out-of-memory traceback after making its folder."""
    per_seed, have = seed_bytes(cfg), machine_memory_bytes()
    need = PROCESS_BYTES + cfg.seeds * per_seed
    if need > have:
        gb = lambda b: f"{b / 2**30:,.1f} GB"  # noqa: E731
        raise UsageError(f"this run needs about {gb(need)} of memory ({cfg.seeds:,} seed(s) x {gb(per_seed)}, mostly "
                         f"the replay buffer of --buffer-size {cfg.buffer_size:,}, plus {gb(PROCESS_BYTES)}) but this "
                         f"machine has {gb(have)}: use fewer --seeds or a smaller --buffer-size")


def _replay_prefix(runs: RunState, n: int) -> RunState:
    """``runs`` with only the first ``n`` slots of every seed's replay buffer: the filled part,
    as a buffer fills from slot 0 and every seed has stored the same number of frames."""
    return dataclasses.replace(runs, replay=replay_map_slots(runs.replay, lambda x: x[:, :n]))


def _save_checkpoint(out: Path, runs: RunState, frame: int, train_seconds: float = 0.0) -> None:
    host = jax.tree_util.tree_map(np.asarray, runs)
    n = int(host.replay.size.max())
    save_pytree(out / CHECKPOINT, (_replay_prefix(host, n), np.int32(frame)),
                {"frame": frame, "replay_size": n, "train_seconds": train_seconds})


def load_checkpoint(out: Path, trainer: Algorithm) -> tuple[RunState, int]:
    """(runs, frame) from ``out``'s checkpoint, the replay buffers back at their full capacity."""
    path = Path(out) / CHECKPOINT
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    n = int(read_meta(path).get("replay_size", trainer.cfg.buffer_size))
    template = jax.eval_shape(lambda t: (_replay_prefix(t[0], n), t[1]), run_template(trainer))
    (runs, frame), _ = load_pytree(path, template)
    empty = trainer.cfg.buffer_size - n  # never-written slots are zeros, as replay_init makes them
    grow = lambda x: np.concatenate([x, np.zeros((x.shape[0], empty) + x.shape[2:], x.dtype)], axis=1)  # noqa: E731
    replay = replay_map_slots(runs.replay, grow)
    return jax.tree_util.tree_map(jnp.asarray, dataclasses.replace(runs, replay=replay)), int(frame)


def _without_replay(tree):
    runs, frame = tree
    return dataclasses.replace(runs, replay=None), frame


def train_seconds(out: Path) -> float | None:
    """The wall-clock seconds a run has trained (to its params.npz, else its last checkpoint),
    over all its resumptions, the work a stop lost after a checkpoint not counted; None for a
    run made before they were kept."""
    path = next((p for p in (Path(out) / PARAMS, Path(out) / CHECKPOINT) if p.exists()), None)
    return None if path is None else read_meta(path).get("train_seconds")


def machine() -> str:
    """This machine in words, as the results record where they were made: CPU model, cores, JAX's device."""
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines() if line.startswith("model name")]
        cpu = names[0] if names else cpu
    device = jax.devices()[0]
    kind = "" if device.device_kind.lower() == device.platform else f" ({device.device_kind})"
    return f"{cpu}, {os.cpu_count()} cores; jax {jax.__version__} on {device.platform}{kind}"


def wall_record(run_dir: Path, eval_seconds: float) -> dict:
    """eval.json's ``wall``: how long a run took to train and to evaluate, and on what."""
    return {"train_seconds": train_seconds(run_dir), "eval_seconds": eval_seconds, "machine": machine()}


def trained_frame(out: Path) -> int | None:
    """The frame a finished run ended at (its params.npz), None while it is not finished."""
    path = Path(out) / PARAMS
    return int(read_meta(path)["frame"]) if path.exists() else None


def load_run(out: Path, trainer: Algorithm | None = None):
    """(trainer, runs, frame) of a run directory, for evaluation and rendering: a finished run's
    params.npz, else its latest checkpoint; ``runs.replay`` is None."""
    out = Path(out)
    cfg, _ = read_run_config(out)
    trainer = trainer or make(cfg)
    if (out / PARAMS).exists():
        (runs, frame), _ = load_pytree(out / PARAMS, jax.eval_shape(_without_replay, run_template(trainer)))
        return trainer, jax.tree_util.tree_map(jnp.asarray, runs), int(frame)
    runs, frame = load_checkpoint(out, trainer)
    return trainer, dataclasses.replace(runs, replay=None), frame


def _cell(x):
    """A metrics.csv value: empty where the figure does not exist (NaN here; a real NaN stops training)."""
    return None if x is None or math.isnan(x) else x


def _chunk_rows(cfg: Config, trainer: Algorithm, out: dict, frame_end: int) -> list[list]:
    """Aggregate one chunk's per-round outputs into metric rows (seed x agent)."""
    updated = np.asarray(out["updated"])
    ret = np.asarray(out["return_sum"]).sum(0) / np.maximum(np.asarray(out["episodes"]).sum(0), 1)[:, None]

    def over_updates(name):
        x = np.asarray(out[name], np.float64)
        return x[updated].mean(0) if updated.any() else np.full(x.shape[1:], np.nan)

    losses = [over_updates(f"{name}_loss") if f"{name}_loss" in out else None for name in CRITICS]  # (S, A)
    rows = []
    names = trainer.env.agent_names
    lam_last = np.asarray(out["lambda"])[-1] if cfg.constrained else None
    risk_last = np.asarray(out["risk_s0"])[-1] if cfg.constrained else None  # estimated in an update only
    for s in range(cfg.seeds):
        for i, name in enumerate(names):
            rows.append([
                frame_end, frame_end // trainer.T, cfg.seed + s, name, ret[s, i],
                *(_cell(None if loss is None else loss[s, i]) for loss in losses),
                _cell(over_updates("actor_loss")[s, i]), _cell(over_updates("q_mean")[s, i]),
                lam_last[s, i] if cfg.constrained else None, risk_last[s, i] if cfg.constrained and updated[-1] else None,
                float(trainer.delta[i]) if cfg.constrained else None,
            ])
    return rows


def _first_non_finite(out: dict) -> tuple[int, int] | None:
    """(round, seed) of the first NaN/inf in a loss, multiplier or estimate, else None."""
    bad = None
    for name in [f"{c}_loss" for c in CRITICS] + ["actor_loss", "q_mean", "lambda", "risk_s0", "return_sum"]:
        if name not in out:
            continue
        x = np.asarray(out[name])
        nf = ~np.isfinite(x.reshape(x.shape[0], x.shape[1], -1)).all(-1)  # (rounds, seeds)
        if nf.any():
            r, s = np.argwhere(nf)[0]
            if bad is None or (r, s) < bad:
                bad = (int(r), int(s))
    return bad


def _note(text: str) -> None:
    """What the run does with its directory: always said, --quiet or not."""
    print(f"riskmarl: {text}", file=sys.stderr, flush=True)


def _open_dir(out: Path, cfg: Config, resume: bool) -> str:
    """What ``train`` does with ``out`` (which exists: the lock made it): ``new`` (it is empty),
    ``restart`` (it holds no checkpoint yet: a run stopped before its first; with another
    configuration too when no metrics row says it trained), ``resume`` or ``finished``.
    Raises UsageError where it must not touch ``out``."""
    if not any(p.name != LOCK for p in out.iterdir()):  # made for the lock, or an empty folder
        return "new"
    finished = (out / PARAMS).exists()
    started = finished or (out / CHECKPOINT).exists()
    if started and not resume:
        raise UsageError(f"{out} already exists and holds a finished run; choose another --out" if finished else
                         f"{out} already exists; pass --resume to continue it, or choose another --out")
    foreign = sorted(p.name for p in out.iterdir() if p.name not in (CONFIG, METRICS, CHECKPOINT, PARAMS, LOCK)
                     and not fnmatch.fnmatch(p.name, TEMP_GLOB))
    if foreign and not started:  # a run directory gets more files (eval.json, ...) only once it has a checkpoint
        raise UsageError(f"{out} exists and is not a riskmarl run directory (it holds {foreign[0]}); "
                         "choose another --out")
    if started or read_metrics(out / METRICS, upto_frame=sys.maxsize):  # else nothing was trained: start afresh
        diff = config_diff(read_run_config(out)[0], cfg)
        if diff:
            raise UsageError(f"{out} was trained with a different configuration:\n  " + "\n  ".join(diff))
    return "finished" if finished else "resume" if started else "restart"


def train(
    cfg: Config,
    out: Path,
    resume: bool = False,
    chunk_episodes: int = 400,
    checkpoint_seconds: float = 300.0,
    keep_checkpoint: bool = False,
    quiet: bool = False,
) -> Path:
    """Train ``cfg`` into ``out`` (or continue it with ``resume``); returns ``out``.

    A directory without a checkpoint yet starts again, ``resume`` or not. SIGINT or SIGTERM
    stops training after the current chunk with a checkpoint and raises Interrupted; a second
    one stops it at once. ``quiet``: no progress display (what happens to ``out`` is still said).
    """
    out = Path(out)
    try:
        trainer = make(cfg)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    check_fits(trainer.cfg)
    if resume and not out.exists():
        raise UsageError(f"--resume: {out} does not exist (nothing to resume)")
    check_output_dir(out)
    with folder_lock(out, LOCK):  # what is in out is decided and changed by one riskmarl at a time
        return _train(trainer, out, resume, chunk_episodes, checkpoint_seconds, keep_checkpoint, quiet)


def _train(trainer: Algorithm, out: Path, resume: bool, chunk_episodes: int, checkpoint_seconds: float,
           keep_checkpoint: bool, quiet: bool) -> Path:
    """:func:`train`'s work, with ``out`` locked."""
    cfg = trainer.cfg  # resolved: the method's values written out
    T = trainer.T
    total_frames = cfg.episodes * T
    how = _open_dir(out, cfg, resume)
    if how == "finished":
        _note(f"{out} has finished training already; nothing to do")
        return out
    if how == "resume":
        _drop_evaluation(out, T)
        chunk_episodes = int(read_run_config(out)[1]["chunk_episodes"])
        runs, frame = load_checkpoint(out, trainer)
        before = float(read_meta(out / CHECKPOINT).get("train_seconds", 0.0))
        remove_temp_files(out)
        _note(f"resuming from episode {frame // T:,} of {cfg.episodes:,}")
    else:
        _check_chunk(chunk_episodes, T, cfg.train_every)
        if how == "restart":
            _note(f"{out} holds no checkpoint yet (stopped before its first one): starting it afresh")
            for name in (CONFIG, METRICS):
                (out / name).unlink(missing_ok=True)
            remove_temp_files(out)
        runs = jax.jit(jax.vmap(trainer.init))(jnp.arange(cfg.seeds) + cfg.seed)
        frame, before = 0, 0.0
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / CONFIG, {
            "config": config_to_dict(cfg), "run": {"chunk_episodes": chunk_episodes},
            "riskmarl_version": __version__,
        })
    chunk_rounds = chunk_episodes * T // cfg.train_every
    metrics_path = out / METRICS
    rows = read_metrics(metrics_path, frame)
    step = jax.jit(trainer.train_chunk, static_argnums=2, donate_argnums=0,
                   compiler_options=training_compiler_options())
    programs = {}  # chunk length -> compiled program: the last chunk may be shorter
    frame_j = jnp.int32(frame)
    start_frame, ckpt_frame, ckpt_time = frame, (frame if how == "resume" else None), None

    def saved() -> str:
        if ckpt_frame is None:
            return f"{out} holds no checkpoint yet"
        return f"the checkpoint in {out} is at episode {ckpt_frame // T:,} of {cfg.episodes:,}"

    clock = time.monotonic()
    spent = lambda: before + time.monotonic() - clock  # noqa: E731
    stopped = None
    with stop.armed(), Progress("train", cfg.episodes, frame // T, cfg.seeds, T, quiet=quiet) as progress:
        try:
            while frame < total_frames:
                n = min(chunk_rounds, (total_frames - frame) // cfg.train_every)
                if n not in programs:
                    with progress.phase("compiling the training program"):
                        programs[n] = step.lower(runs, frame_j, n).compile()
                runs, frame_j, chunk_out = programs[n](runs, frame_j)
                chunk_out = jax.device_get(chunk_out)
                bad = _first_non_finite(chunk_out)
                if bad is not None:
                    r, s = bad
                    at = int(chunk_out["frame"][r])
                    kept = "no checkpoint is" if ckpt_frame is None else f"the last good checkpoint (frame {ckpt_frame}) is"
                    raise TrainingDiverged(
                        f"NaN/inf in training: seed {cfg.seed + s} at frame {at} (episode {at // T}); "
                        f"training stopped, {kept} kept in {out}"
                    )
                frame = int(frame_j)
                new_rows = _chunk_rows(cfg, trainer, chunk_out, frame)
                rows.extend(new_rows)
                progress.update(frame // T, _team_returns(cfg, trainer.env.agent_names, new_rows),
                                steady=bool(chunk_out["updated"].all()))
                write_metrics(metrics_path, rows)
                due = ckpt_time is None or time.monotonic() - ckpt_time >= checkpoint_seconds  # the first soon
                if frame < total_frames and (due or stop.requested()):
                    _save_checkpoint(out, runs, frame, spent())
                    ckpt_time, ckpt_frame = time.monotonic(), frame
                if stop.requested() and frame < total_frames:
                    stopped = stop.requested()
                    break
            else:
                _drop_evaluation(out, T)  # one made meanwhile (evaluate --partial) is of a checkpoint
                _finish(out, runs, frame, keep_checkpoint or start_frame == total_frames, spent())
        except Interrupted as e:  # a second signal: at once
            raise Interrupted(e.signum, f"{e}; {saved()}") from None
    if stopped is not None:
        raise Interrupted(stopped, f"{signal.Signals(stopped).name}: training stopped; {saved()}")
    return out


def _drop_evaluation(out: Path, episode_steps: int) -> None:
    """Remove the evaluation of a checkpoint (riskmarl evaluate --partial) before training goes
    on: it would describe a run that no longer exists, and make a later evaluate ask for --force.
    eval.json first: its presence marks a finished evaluation, so no reader sees half of one."""
    found = [name for name in (EVAL_JSON, EVAL_NPZ) if (out / name).exists()]
    if not found:
        return
    try:  # what it measured, if it says: a file to remove need not be a valid one
        frames = json.loads((out / EVAL_JSON).read_text())["trained_frames"]
        at = f" at episode {int(frames) // episode_steps:,}"
    except (OSError, ValueError, KeyError, TypeError):
        at = ""
    for name in (EVAL_JSON, EVAL_NPZ):
        (out / name).unlink(missing_ok=True)
    _note(f"removed {' and '.join(found)}, the evaluation of the checkpoint{at}: stale once training goes on; "
          f"evaluate the run again when it is done")


def _finish(out: Path, runs: RunState, frame: int, keep_checkpoint: bool, seconds: float) -> None:
    """params.npz, then the checkpoint goes unless kept (params.npz marks the run finished)."""
    if keep_checkpoint:
        _save_checkpoint(out, runs, frame, seconds)
    save_pytree(out / PARAMS, _without_replay((runs, np.int32(frame))), {"frame": frame, "train_seconds": seconds})
    if not keep_checkpoint:
        (out / CHECKPOINT).unlink(missing_ok=True)


def _check_chunk(chunk_episodes: int, episode_steps: int, train_every: int) -> None:
    if chunk_episodes < 1 or (chunk_episodes * episode_steps) % train_every:
        raise UsageError(f"--chunk-episodes x {episode_steps} (the episode length) must be a positive multiple of "
                         f"--train-every ({train_every}), got {chunk_episodes}")


def _team_returns(cfg: Config, names: tuple[str, ...], rows: list[list]) -> dict[str, float]:
    """Mean over seeds of each team's summed episode return, for the progress line (the adversaries'
    only where there are any); ``names``: the agents, world order."""
    adversaries = set(names[:cfg.adversaries])
    adv = np.zeros(cfg.seeds)
    good = np.zeros(cfg.seeds)
    for r in rows:
        s = r[2] - cfg.seed
        (adv if r[3] in adversaries else good)[s] += r[4]
    return ({"adv": float(adv.mean())} if adversaries else {}) | {"good": float(good.mean())}
