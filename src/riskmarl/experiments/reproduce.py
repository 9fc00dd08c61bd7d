"""The paper's protocol (docs/algorithm.md, "Protocol") end to end: resumable, on this machine or on Ray.

For every scenario (N adversaries, M good agents):

1. train MADDPG for every seed and evaluate it (docs/algorithm.md, "Metrics");
2. delta_i = 0.5 * (MADDPG's ``vor`` of agent i, mean over seeds);
3. train RC-MADDPG with those deltas, once per constraint mode, and its control (the same
   with the multiplier held at 0), and evaluate them the same way;

then write Table 1 and the plots (:mod:`riskmarl.experiments.report`). Layout of ``DIR`` (its
names and files: :mod:`riskmarl.experiments.layout`)::

    protocol.json                      the preset, the overrides, every resolved setting and the
                                       job split; written once, checked on every rerun
    1v1/maddpg/seeds_0-14/             one job: a train run dir (config.json, params.npz,
                                       metrics.csv) and its evaluation (eval.json, eval_returns.npz)
    1v1/maddpg/eval.json               the evaluation of all seeds (the jobs' raw returns merged)
    1v1/delta.json                     the deltas and the MADDPG vor they come from
    1v1/rc-maddpg-target/...           as maddpg/, one folder per constraint mode
    1v1/rc-maddpg-target-lambda0/...   the same with the multiplier held at 0 (the control), or
                                       held at each value of a frontier (Protocol.frontier)
    table1.md, table1.csv, plots/      riskmarl.experiments.report
    .jax_cache/                        compiled programs (JAX's persistent cache; safe to delete)

Resumability: a job's training is finished when its params.npz is at the final frame,
its evaluation when its eval.json exists; finished work is skipped, unfinished training
continues from its last checkpoint (``run.train(resume=True)``; a job stopped before
its first checkpoint starts again). With the ``local`` backend SIGINT or SIGTERM stops
the jobs at the next safe point: after the current training chunk and its checkpoint,
or after the current evaluation. Rerunning with another setting on the same ``DIR``
raises :class:`UsageError` naming the setting.

Scale: the seeds of one (scenario, algorithm) are vmapped in one program, split into
jobs of contiguous seeds as the memory budget needs (:func:`seed_bytes`). The split is
decided when ``DIR`` is made and recorded, so every later run, on either backend, runs
exactly the same programs. ``local`` runs the jobs one after another in this process
(JAX starts once); ``ray`` sends each job to a Ray task (``DIR`` must then be on a file
system every Ray node sees, and riskmarl installed on every node). Each seed's
numbers depend only on its seed, so both backends give the same results bit for bit.
Compiled programs are cached in ``DIR/.jax_cache`` unless JAX already has a cache
directory (``JAX_COMPILATION_CACHE_DIR``): the jobs of one (scenario, algorithm) run
the same program, and a resumed run compiles nothing it compiled before.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Literal

import jax
import numpy as np

from riskmarl import __version__
from riskmarl.algos import Config, make
from riskmarl.atomic import atomic_write
from riskmarl.errors import UsageError
from riskmarl.experiments import stop
from riskmarl.experiments.eval_stats import summarise_returns
from riskmarl.experiments.evaluate import EvalSettings, evaluate_runs
from riskmarl.experiments.files import folder_lock
from riskmarl.experiments.layout import (
    CACHE_DIR, CHECKPOINT, DELTA_JSON, EVAL_JSON, EVAL_NPZ, LOCK, PROTOCOL_JSON, Stage, evaluated, group_name,
    merged_wall, read_delta, read_eval, read_protocol, read_summary, scenario_name, stages, write_delta, write_eval,
    write_protocol,
)
from riskmarl.experiments.progress import Progress
from riskmarl.experiments.protocol import Protocol, resolve
from riskmarl.experiments.report import write_results
from riskmarl.experiments.run import (
    PROCESS_BYTES, config_from_dict, config_to_dict, load_run, machine_memory_bytes, read_run_config, seed_bytes, train,
    trained_frame, wall_record,
)

# ---------------------------------------------------------------------- jobs
def split_seeds(n_seeds: int, per_job: int) -> list[list[int]]:
    """Contiguous [first, last] seed groups of at most ``per_job`` seeds, sizes as equal as possible."""
    n_jobs = -(-n_seeds // max(1, per_job))
    bounds = [round(i * n_seeds / n_jobs) for i in range(n_jobs + 1)]
    return [[a, b - 1] for a, b in zip(bounds[:-1], bounds[1:])]


def plan_jobs(protocol: Protocol, memory_bytes: float) -> dict[str, list[list[int]]]:
    """The seed groups of every (scenario, algorithm): ``{"1v1/maddpg": [[0, 14], [15, 29]], ...}``."""
    plan = {}
    for s in protocol.scenarios:
        for st in stages(protocol):
            per_seed = seed_bytes(stage_config(protocol, s, st, (0.0,) if st.mode else ()))
            per_job = int((memory_bytes - PROCESS_BYTES) // per_seed)
            if per_job < 1:
                raise UsageError(
                    f"--memory-gb {memory_bytes / 2**30:.2f} is too small: one seed of {scenario_name(s)} "
                    f"{st.name} needs about {(PROCESS_BYTES + per_seed) / 2**30:.2f} GB"
                )
            plan[f"{scenario_name(s)}/{st.name}"] = split_seeds(protocol.seeds, per_job)
    return plan


def stage_config(protocol: Protocol, scenario, stage: Stage, delta=()) -> Config:
    """The Config of all seeds of one stage of a scenario."""
    return protocol.config(scenario, stage.algo, stage.mode, delta, stage.held)


def default_memory_gb() -> float:
    """60% of this machine's RAM."""
    return 0.6 * machine_memory_bytes() / 2**30


@dataclasses.dataclass(frozen=True)
class Job:
    """One train run dir over a contiguous group of seeds, and its evaluation (plain data: Ray ships it)."""

    run_dir: str
    config: dict  # config_to_dict of the group's Config
    eval_settings: dict
    eval_seed: int
    chunk_episodes: int
    memory_bytes: int  # what the job declares to Ray's scheduler
    cache_dir: str  # JAX's persistent compilation cache, shared by all jobs
    checkpoint_seconds: float
    final_frame: int  # the frame of params.npz when training is done

    @property
    def label(self) -> str:
        return "/".join(Path(self.run_dir).parts[-3:])


def use_compilation_cache(path) -> None:
    """Cache compiled programs in ``path`` unless JAX has a cache directory already
    (it only takes effect before the process's first compilation)."""
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str(path))


def run_job(job: Job, quiet: bool = False) -> str:
    """Train (or continue, or skip) one job, then evaluate it unless eval.json exists."""
    use_compilation_cache(job.cache_dir)
    cfg = config_from_dict(job.config)
    run_dir = Path(job.run_dir)
    if trained_frame(run_dir) != job.final_frame:
        stop.check(f"training {job.label}")
        _say(quiet, f"[{job.label}] training ({cfg.seeds} seeds x {cfg.episodes} episodes)")
        train(cfg, run_dir, resume=run_dir.exists(), chunk_episodes=job.chunk_episodes,
              checkpoint_seconds=job.checkpoint_seconds, quiet=quiet)
    if not evaluated(run_dir):
        stop.check(f"evaluating {job.label}")
        _say(quiet, f"[{job.label}] evaluating")
        trainer, runs, frame = load_run(run_dir)
        clock = time.monotonic()
        with Progress("evaluate", quiet=quiet) as progress:
            summary, raw = evaluate_runs(trainer, runs, jax.random.PRNGKey(job.eval_seed), progress=progress,
                                         **job.eval_settings)
        summary["trained_frames"] = frame
        summary["wall"] = wall_record(run_dir, time.monotonic() - clock)
        write_eval(run_dir, summary, raw)
    return job.run_dir


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        print(text, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------- backends
def _import_ray():
    try:
        import ray
    except ImportError:
        raise UsageError("--backend ray needs Ray: pip install 'riskmarl[ray]'") from None
    return ray


def run_jobs(jobs: list[Job], backend: str, ray_address: str | None, quiet: bool) -> None:
    """Run every job: in this process one after another (``local``), or as Ray tasks (``ray``)."""
    todo = [j for j in jobs if not _job_done(j)]
    for j in jobs:
        if j not in todo:
            _say(quiet, f"[{j.label}] done, skipped")
    if not todo:
        return
    if backend == "local":
        with stop.armed():  # a signal stops the jobs at their next safe point (see run_job)
            for j in todo:
                run_job(j, quiet)
        return
    ray = _import_ray()
    if not ray.is_initialized():
        ray.init(address=ray_address)
    # Ray schedules by the memory a job declares, so jobs on one node never exceed it together
    task = ray.remote(run_job)
    refs = [task.options(memory=j.memory_bytes, name=j.label).remote(j, True) for j in todo]
    for done in ray.get(refs):
        _say(quiet, f"[{'/'.join(Path(done).parts[-3:])}] finished on Ray")


def _job_done(job: Job) -> bool:
    """Trained and evaluated: its eval.json (written last) records the final frame. Results kept
    without parameters or raw returns (riskmarl keep) count, so a reproduction
    continues from them without retraining."""
    summary = read_summary(Path(job.run_dir))
    return summary is not None and summary.get("trained_frames") == job.final_frame


# ---------------------------------------------------------------------- the protocol
def open_dir(out: Path, preset: str, protocol: Protocol, overrides: dict, memory_gb: float | None,
             quiet: bool = False, delta_from: Path | None = None) -> dict:
    """protocol.json of ``out``: written for a new ``out``, checked against this command otherwise.

    The job split is made once, for the memory budget of the first run; later runs keep it
    (a different split could change the last bits of the results).
    """
    path = out / PROTOCOL_JSON
    if path.exists():
        saved, theirs = read_protocol(out)
        diffs = []
        if saved["preset"] != preset:
            diffs.append(f"preset: {out} was made with {saved['preset']!r}, this command gives {preset!r}")
        given = None if delta_from is None else str(delta_from)
        if saved.get("delta_from") != given:
            diffs.append(f"delta_from: {out} was made with {saved.get('delta_from')!r}, this command gives {given!r}")
        # read through Protocol, so that a setting added since the file was written takes its old meaning
        diffs += _diff(theirs.to_json(), protocol.to_json())
        if diffs:
            raise UsageError(f"{out} holds a reproduction with other settings (use another --out):\n  "
                             + "\n  ".join(diffs))
        if memory_gb is not None and memory_gb != saved["memory_gb"]:
            _say(quiet, f"keeping the job split of {path} (made for --memory-gb {saved['memory_gb']:.2f})")
        return saved
    if out.exists() and any(p.name != LOCK for p in out.iterdir()):  # LOCK: this process's
        raise UsageError(f"{out} exists and is not a reproduction (no {PROTOCOL_JSON}); choose another --out")
    memory_gb = default_memory_gb() if memory_gb is None else memory_gb
    record = {
        "preset": preset,
        "delta_from": None if delta_from is None else str(delta_from),
        "overrides": {k: v for k, v in overrides.items() if v is not None},
        "settings": protocol.to_json(),
        "memory_gb": memory_gb,
        "jobs": plan_jobs(protocol, memory_gb * 2**30),
        "riskmarl_version": __version__,
    }
    write_protocol(out, record)
    return record


def _diff(saved: dict, given: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(saved) | set(given)):
        a, b = saved.get(k), given.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: saved {a!r}, this command gives {b!r}")
    return out


def stage_jobs(out: Path, record: dict, protocol: Protocol, checkpoint_seconds: float,
               scenario, stage: Stage, delta=()) -> list[Job]:
    """The jobs of one stage of a scenario, with their seed groups from protocol.json (seed
    indices, counted from the protocol's first seed)."""
    key = f"{scenario_name(scenario)}/{stage.name}"
    cfg = stage_config(protocol, scenario, stage, delta)
    per_seed = seed_bytes(cfg)
    final_frame = cfg.episodes * make(cfg).T
    first = protocol.seed
    return [
        Job(
            run_dir=str(out / key / group_name(first + a, first + b)),
            config=config_to_dict(dataclasses.replace(cfg, seed=first + a, seeds=b - a + 1)),
            eval_settings=protocol.eval_settings(),
            eval_seed=protocol.eval_seed,
            chunk_episodes=protocol.chunk_episodes,
            memory_bytes=PROCESS_BYTES + per_seed * (b - a + 1),
            cache_dir=str(out / CACHE_DIR),
            checkpoint_seconds=checkpoint_seconds,
            final_frame=final_frame,
        )
        for a, b in record["jobs"][key]
    ]


def adopt_maddpg(reference: Path, out: Path, jobs: list[Job], protocol: Protocol, quiet: bool) -> None:
    """Copy the finished MADDPG jobs of the reproduction ``reference`` (--maddpg-from) into
    ``jobs``' folders in ``out`` instead of training them. They must be the same runs: each job's
    config.json equal to the one this protocol gives (Protocol.config: MADDPG's does not depend
    on RC-MADDPG's settings) and the same evaluation, so every figure is the one training here
    would give. Checkpoints are not copied; a job already here is left as it is."""
    ours, theirs = protocol.evaluation(), read_protocol(reference)[1].evaluation()
    if ours != theirs:
        raise UsageError(f"--maddpg-from {reference}: its evaluation differs:\n  " + "\n  ".join(_diff(theirs, ours)))
    todo = [job for job in jobs if not Path(job.run_dir).exists()]
    sources = [reference / Path(job.run_dir).relative_to(out) for job in todo]
    for job, src in zip(todo, sources):  # every job checked before any is copied
        saved = config_to_dict(read_run_config(src)[0]) if src.exists() else None
        if saved is not None and saved != job.config:
            raise UsageError(f"--maddpg-from {reference}: {src} was trained with other settings:\n  "
                             + "\n  ".join(_diff(saved, job.config)))
        if not _job_done(dataclasses.replace(job, run_dir=str(src))):
            raise UsageError(f"--maddpg-from {reference}: {src} is not a finished MADDPG job (trained and "
                             "evaluated, with the same seed split): finish that reproduction first")
    for job, src in zip(todo, sources):
        tmp = Path(f"{job.run_dir}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src, tmp, ignore=shutil.ignore_patterns(CHECKPOINT))
        os.replace(tmp, job.run_dir)  # whole or not at all
        _say(quiet, f"[{job.label}] copied from {src}")
    # with each stage's merged evaluation: results kept without raw returns cannot be merged again
    for stage in {Path(job.run_dir).parent for job in todo}:
        theirs = reference / stage.relative_to(out)
        if (theirs / EVAL_JSON).exists() and not (stage / EVAL_JSON).exists():
            for name in (EVAL_NPZ, EVAL_JSON):  # eval.json last: it marks the merge done
                if (theirs / name).exists():
                    atomic_write(stage / name, lambda f: f.write((theirs / name).read_bytes()))


def merge_evaluations(stage_dir: Path, jobs: list[Job], protocol: Protocol) -> dict:
    """The stage's eval.json over all its seeds, from its jobs' raw returns (written once)."""
    summary = read_summary(stage_dir)
    if summary is not None:
        return summary
    parts = [read_eval(j.run_dir) for j in jobs]
    raw = {k: np.concatenate([p[1][k] for p in parts]) for k in parts[0][1]}
    cfg = dataclasses.replace(config_from_dict(jobs[0].config), seeds=protocol.seeds)
    settings = EvalSettings(**protocol.eval_settings())
    summary = summarise_returns(make(cfg), raw, settings, jax.random.PRNGKey(protocol.eval_seed))
    summary["trained_frames"] = parts[0][0]["trained_frames"]
    summary["wall"] = merged_wall([p[0].get("wall") for p in parts])
    summary["jobs"] = [Path(j.run_dir).name for j in jobs]
    write_eval(stage_dir, summary, raw)
    return summary


def deltas_from(maddpg_summary: dict) -> list[float]:
    """docs/algorithm.md, "Protocol" step 2: delta_i = 0.5 * (vor of agent i, mean over seeds)."""
    vor = [a["mean"] for a in maddpg_summary["mean_ci"]["vor"]["agents"]]
    if any(v is None for v in vor):
        raise RuntimeError(f"MADDPG's vor is not finite ({vor}); no delta can be derived")
    return [0.5 * v for v in vor]


def write_deltas(scenario_dir: Path, maddpg_summary: dict, taken: Path | None = None) -> list[float]:
    """delta.json (written once; a rerun must derive the same deltas): from this reproduction's
    MADDPG, or from the delta.json of ``taken``, another's scenario folder (--delta-from)."""
    delta = deltas_from(maddpg_summary) if taken is None else read_delta(taken)
    source = f"{scenario_dir.name}/{Stage('maddpg').name}/{EVAL_JSON}" if taken is None else str(taken / DELTA_JSON)
    saved = read_delta(scenario_dir)
    if saved is not None:
        if saved != delta:
            raise UsageError(f"{scenario_dir / DELTA_JSON} holds deltas {saved} but {source} gives {delta}; "
                             "it was changed by hand: remove the RC-MADDPG folders and delta.json to redo them")
        return saved
    rule = "delta_i = 0.5 * mean over seeds of MADDPG's vor_i (docs/algorithm.md, Protocol)"
    write_delta(scenario_dir, {
        "rule": rule if taken is None else f"the deltas of the same protocol at its first seeds ({rule})",
        "agents": maddpg_summary["agents"],
        "maddpg_vor_mean": [a["mean"] for a in maddpg_summary["mean_ci"]["vor"]["agents"]],
        "delta": delta,
        "source": source,
    })
    return delta


def delta_sources(reference: Path, preset: str, protocol: Protocol) -> dict[tuple[int, int], Path]:
    """Each scenario's folder in ``reference`` (--delta-from), with its delta.json: the same preset
    and settings as ``protocol`` at other seeds, whose seeds the report then joins with this one's."""
    record, theirs = read_protocol(reference)
    diffs = ([f"preset: {record['preset']!r} there, {preset!r} here"] if record["preset"] != preset else [])
    diffs += _diff(theirs.but_seeds(), protocol.but_seeds())
    if diffs:
        raise UsageError(f"--delta-from {reference}: it is another protocol, not the same at other seeds:\n  "
                         + "\n  ".join(diffs))
    if theirs.seeds_overlap(protocol):
        raise UsageError(f"--delta-from {reference}: its seeds {theirs.seed}-{theirs.seed + theirs.seeds - 1} overlap "
                         f"this command's {protocol.seed}-{protocol.seed + protocol.seeds - 1}")
    paths = {s: reference / scenario_name(s) for s in protocol.scenarios}
    missing = [str(p / DELTA_JSON) for p in paths.values() if read_delta(p) is None]
    if missing:
        raise UsageError(f"--delta-from {reference}: no deltas yet in {', '.join(missing)}: run its MADDPG first")
    return paths


def reproduce(
    out: Path,
    preset: str,
    overrides: dict[str, Any] | None = None,
    backend: Literal["local", "ray"] = "local",
    ray_address: str | None = None,
    memory_gb: float | None = None,
    checkpoint_minutes: float = 5.0,
    quiet: bool = False,
    maddpg_from: Path | None = None,
    delta_from: Path | None = None,
):
    """Run (or continue) the protocol into ``out``, then write the report; returns the Report
    (a Frontier for a protocol with held multipliers).

    ``overrides`` are Protocol fields (and TRAINING_OVERRIDES) to change in the preset;
    None means the preset's value. The other arguments say how to run, not what;
    ``maddpg_from`` takes the MADDPG stages from another reproduction (:func:`adopt_maddpg`).
    ``delta_from`` takes the deltas of the same protocol at other seeds (:func:`delta_sources`),
    a setting recorded in protocol.json as the preset is.
    """
    out = Path(out)
    overrides = dict(overrides or {})
    protocol = resolve(preset, overrides)
    if backend not in ("local", "ray"):
        raise UsageError(f"--backend must be local or ray, got {backend!r}")
    if backend == "ray":
        _import_ray()
    if memory_gb is not None and memory_gb <= 0:
        raise UsageError(f"--memory-gb must be > 0, got {memory_gb}")
    if checkpoint_minutes < 0:
        raise UsageError(f"--checkpoint-minutes must be >= 0, got {checkpoint_minutes}")
    taken = {} if delta_from is None else delta_sources(Path(delta_from), preset, protocol)
    with folder_lock(out, LOCK):  # one riskmarl at a time decides and changes what is in out
        record = open_dir(out, preset, protocol, overrides, memory_gb, quiet, delta_from)

        def run_stage(specs):
            """The jobs of these (scenario, stage, delta), then each stage's merge: on Ray all in one
            batch; locally one stage after another, each merged (and so reported) when it is done."""
            jobs = {spec: stage_jobs(out, record, protocol, checkpoint_minutes * 60, *spec) for spec in specs}
            batches = [[spec] for spec in jobs] if backend == "local" else [list(jobs)]
            merged = {}
            for batch in batches:
                run_jobs([j for spec in batch for j in jobs[spec]], backend, ray_address, quiet)
                for spec in batch:
                    stage_dir = out / scenario_name(spec[0]) / spec[1].name
                    merged[spec[:2]] = merge_evaluations(stage_dir, jobs[spec], protocol)
            return merged

        maddpg, *rc = stages(protocol)
        if maddpg_from is not None:
            adopt_maddpg(Path(maddpg_from), out,
                         [j for s in protocol.scenarios
                          for j in stage_jobs(out, record, protocol, checkpoint_minutes * 60, s, maddpg)],
                         protocol, quiet)
        firsts = run_stage([(s, maddpg) for s in protocol.scenarios])
        deltas = {s: write_deltas(out / scenario_name(s), firsts[(s, maddpg)], taken.get(s))
                  for s in protocol.scenarios}
        run_stage([(s, st, tuple(deltas[s])) for s in protocol.scenarios for st in rc])
        return write_results(out)

