"""The riskmarl command line: train, evaluate, render, reproduce, frontier, report, demo, and the
studies' tools compare, pool and keep.

Every option of the training configuration is a flag (``riskmarl train --help``). Bad
input never produces a traceback: one message on stderr and exit code 2; a diverged
run (NaN/inf) exits with 3 and keeps its last good checkpoint.
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import sys
import time
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, TypeVar, Union

import tyro

from riskmarl.algos.config import ActorTerm, Constraint, Dynamics, Estimate, Method, Multiplier, Schedule, Task, VarianceCritic
from riskmarl.algos.methods import FRONTIER_LAMBDAS
from riskmarl.envs.jaxmarl import PREFIX
from riskmarl.errors import CheckpointError, Interrupted, TrainingDiverged, UsageError
from riskmarl.experiments.evaluate import EvalSettings
from riskmarl.experiments.protocol import PRESETS, HeldFor
from riskmarl.options import TrainConfig

Preset = Literal[tuple(PRESETS)]
EXIT_USAGE = 2
EXIT_DIVERGED = 3


def train(
    out: Path,
    config: Annotated[TrainConfig, tyro.conf.arg(name="")],
    resume: bool = False,
    chunk_episodes: int = 400,
    checkpoint_minutes: float = 5.0,
    keep_checkpoint: bool = False,
    quiet: bool = False,
) -> None:
    """Train MADDPG or RC-MADDPG on an MPE task (Keep-Away by default), all seeds in one program.

    Examples:
      riskmarl train --algo maddpg --episodes 2000 --seeds 2 --out runs/maddpg
      riskmarl train --algo rc-maddpg --delta 0.05 --episodes 2000 --seeds 2 --out runs/rc
      riskmarl train --algo rc-maddpg --delta 0.05 --episodes 2000 --seeds 2 --out runs/rc --resume

    Ctrl-C (SIGINT) or SIGTERM stops a run after its current chunk with a checkpoint, which
    the same command plus --resume continues.

    Args:
        out: run directory to create (config.json, metrics.csv, checkpoint.npz; params.npz when finished).
        config: the algorithm and environment (every field of riskmarl.algos.Config is an option).
        resume: continue the run in --out from its checkpoint (same options as before).
        chunk_episodes: episodes per seed between two progress and metrics updates.
        checkpoint_minutes: time between two checkpoints; the first follows the first chunk.
        keep_checkpoint: keep checkpoint.npz (and with it the replay buffer) when the run finishes.
        quiet: no progress display.
    """
    from riskmarl.experiments.run import train as run_training

    run_training(config.config(), out, resume=resume, chunk_episodes=chunk_episodes,
                 checkpoint_seconds=checkpoint_minutes * 60, keep_checkpoint=keep_checkpoint, quiet=quiet)
    print(f"trained: {out}  (next: riskmarl evaluate {out})")


def evaluate(
    run_dir: tyro.conf.Positional[Path],
    episodes: int = EvalSettings.episodes,
    start_states: int = EvalSettings.start_states,
    rollouts: int = EvalSettings.rollouts,
    continuing_steps: int = EvalSettings.continuing_steps,
    actions: Literal["sample", "argmax"] = "sample",
    seed: int = 12345,
    force: bool = False,
    partial: bool = False,
) -> None:
    """Evaluate a trained run: returns, total variance and vor per agent and team, with 95% CIs.

    Writes RUN_DIR/eval.json (summary) and RUN_DIR/eval_returns.npz (raw per-episode returns).
    An unfinished run (stopped, or still training) is refused unless --partial; training it
    further (train --resume) removes that evaluation.

    Args:
        run_dir: a directory written by riskmarl train.
        episodes: independent episodes for return_mean and return_var_total.
        start_states: start states S for vor (each with --rollouts rollouts).
        rollouts: rollouts K per start state, each with independent policy noise.
        continuing_steps: length of the rollouts of vor_continuing (no reset after step 25).
        actions: sample the stochastic policy (reference) or take its argmax.
        seed: seed of the evaluation's randomness.
        force: overwrite an existing eval.json.
        partial: evaluate an unfinished run's checkpoint (eval.json then records "partial": true and how much it trained).
    """
    import jax

    from riskmarl.experiments.evaluate import evaluate_runs
    from riskmarl.experiments.files import check_output_dir
    from riskmarl.experiments.layout import EVAL_JSON, EVAL_NPZ, write_eval
    from riskmarl.experiments.progress import Progress
    from riskmarl.experiments.run import load_run, wall_record

    for name, v in (("episodes", episodes), ("start-states", start_states), ("rollouts", rollouts),
                    ("continuing-steps", continuing_steps)):
        if v < 1:
            raise UsageError(f"--{name} must be >= 1, got {v}")
    if rollouts < 2:
        raise UsageError("--rollouts must be >= 2 (a variance needs two samples)")
    if (run_dir / EVAL_JSON).exists() and not force:
        raise UsageError(f"{run_dir / EVAL_JSON} exists; pass --force to overwrite it")
    trainer, runs, frame = load_run(run_dir)
    unfinished = _unfinished(run_dir, frame, trainer.cfg.episodes, trainer.T, partial)
    check_output_dir(run_dir, "RUN_DIR")
    clock = time.monotonic()
    with Progress("evaluate") as progress:
        summary, raw = evaluate_runs(trainer, runs, jax.random.PRNGKey(seed), progress=progress, episodes=episodes,
                                     start_states=start_states, rollouts=rollouts,
                                     continuing_steps=continuing_steps, actions=actions)
    summary["trained_frames"] = frame
    summary |= unfinished
    summary["wall"] = wall_record(run_dir, time.monotonic() - clock)
    write_eval(run_dir, summary, raw)
    _print_eval(summary)
    print(f"wrote {run_dir / EVAL_JSON} and {run_dir / EVAL_NPZ}")


def _unfinished(run_dir: Path, frame: int, episodes: int, episode_steps: int, partial: bool) -> dict:
    """eval.json's record of an unfinished run (none for a finished one), or UsageError without
    --partial: figures of a checkpoint read as the run's would report a run that was not trained."""
    if frame >= episodes * episode_steps:
        return {}
    done = frame // episode_steps
    if not partial:
        raise UsageError(f"{run_dir} is unfinished: trained {done:,} of {episodes:,} episodes ({done / episodes:.0%}); "
                         "finish it with riskmarl train ... --resume, or pass --partial to evaluate its checkpoint")
    return {"partial": True, "trained_episodes": done, "training_episodes": episodes, "trained_fraction": done / episodes}


def _print_eval(summary: dict, console=None) -> None:
    """eval.json's figures per agent and team on the terminal, in the fullest form that fits its
    width (an 80-column terminal: each CI under its mean, or the means alone), then each agent's
    bound and the seeds within it."""
    from rich.table import Table

    from riskmarl.experiments.layout import EVAL_JSON
    from riskmarl.experiments.report import print_fitted, screen_console
    from riskmarl.experiments.tables import ci_text

    console = screen_console(console)
    seeds = summary["seeds"]
    partial = (f" (partial: {summary['trained_episodes']:,} of {summary['training_episodes']:,} episodes)"
               if summary.get("partial") else "")
    cvar_bound = summary.get("settings", {}).get("risk") == "cvar" and "delta" in summary
    metrics = [m for m in ("return_mean", "return_var_total", "vor", "vor_continuing", "vor_critic")
               + (("cvar_total",) if cvar_bound else ()) if m in summary["mean_ci"]]
    names = list(summary["agents"]) + [f"team {t}" for t in summary["teams"]]

    def rows(sep):
        out = []
        for i, name in enumerate(names):
            group, j = ("agents", i) if i < len(summary["agents"]) else ("teams", i - len(summary["agents"]))
            entries = [(summary["mean_ci"][m].get(group) or []) for m in metrics]
            out.append([name] + ["" if j >= len(e) or e[j] is None else
                                 ci_text((e[j]["mean"], *e[j]["ci95"]), 3, sep=sep) for e in entries])
        return out

    header = ["agent"] + [m.replace("_", "\n", 1) for m in metrics]
    print_fitted(console, f"evaluation{partial}: mean over {len(seeds)} seeds [95% bootstrap CI across seeds]",
                 [(header, rows(" "), None), (header, rows("\n"), None),
                  (header, rows(None), f"(on this screen: means only; their CIs: mean_ci in {EVAL_JSON})")], left=1)
    if len(seeds) < 5:  # a percentile bootstrap of a few values spans about their range
        console.print(f"{len(seeds)} seed(s): with fewer than 5 a bracket is about the range of the seeds' values, "
                      "not a 95% CI (each seed's values: per_seed in eval.json)")
    if "delta" in summary:
        within = "cvar_total >= delta" if cvar_bound else "vor <= delta"
        bound = Table(title=f"rc-maddpg: each agent's bound delta on its {within.split()[0]}, and the seeds within it")
        for column in ("agent", "delta", f"seeds with {within}"):
            bound.add_column(column, justify="left" if column == "agent" else "right", overflow="fold")
        for i, agent in enumerate(summary["agents"]):
            under = [str(seed) for seed, ok in zip(seeds, summary["satisfied"]) if ok[i]]
            bound.add_row(agent, f"{summary['delta'][i]:.4g}",
                          f"{len(under)}/{len(seeds)}" + (f": {', '.join(under)}" if under else ""))
        console.print(bound)


def render(
    run_dir: tyro.conf.Positional[Optional[Path]] = None,
    out: Optional[Path] = None,
    run_index: int = 0,
    task: Task = "keepaway",
    adversaries: int = 1,
    good: int = 1,
    obstacles: Optional[int] = None,
    dynamics: Dynamics = "classic",
    action_form: Literal["vector", "discrete"] = "vector",
    seed: int = 0,
    fps: int = 10,
) -> None:
    """Animated GIF of one episode: of a trained run's policies (RUN_DIR), or random actions.

    Args:
        run_dir: a trained run; without it the episode uses random actions.
        out: GIF to write (default RUN_DIR/episode.gif, or TASK_random.gif).
        run_index: which of the run's seeds to show (0-based).
        task: the environment, without RUN_DIR.
        adversaries: N, without RUN_DIR.
        good: M, without RUN_DIR.
        obstacles: predator-prey's obstacles (default 2), without RUN_DIR.
        dynamics: environment physics, without RUN_DIR.
        action_form: random action form, without RUN_DIR.
        seed: seed of the episode.
        fps: frames per second of the GIF.
    """
    import jax

    from riskmarl import envs
    from riskmarl.envs import render as rd
    from riskmarl.experiments.files import check_output_file

    key = jax.random.PRNGKey(seed)
    if run_dir is None:
        env = envs.make(task, adversaries, good, dynamics, obstacles, action_form)
        policy, title = rd.random_policy(env), f"{env.title}, random actions, {dynamics}"
        out = out or Path(f"{task}_random.gif")
    else:
        from riskmarl.experiments.run import load_run

        trainer, runs, _ = load_run(run_dir)
        if not 0 <= run_index < trainer.cfg.seeds:
            raise UsageError(f"--run-index must be in 0..{trainer.cfg.seeds - 1}, got {run_index}")
        actors = jax.tree_util.tree_map(lambda x: x[run_index], runs.actors)
        env = trainer.env

        def policy(k, obs):
            return trainer.policy(actors, obs, k, "sample")[0]

        title = f"{trainer.cfg.algo}, seed {trainer.cfg.seed + run_index}"
        out = out or Path(run_dir) / "episode.gif"
    check_output_file(out)
    states, rewards = rd.rollout_states(env, policy, key, env.max_steps)
    rd.write_gif(env, states, rewards, out, fps=fps, title=title)
    print(f"wrote {out}")


@dataclasses.dataclass(frozen=True)
class HowToRun:
    """How ``reproduce`` and ``frontier`` run their jobs; nothing here changes a result."""

    backend: Literal["local", "ray"] = "local"
    """local (jobs one after another in this process) or ray (one Ray task per job)."""
    ray_address: Annotated[Optional[str], tyro.conf.DisallowNone] = None
    """The Ray cluster for --backend ray (default: start a local Ray)."""
    memory_gb: Annotated[Optional[float], tyro.conf.DisallowNone] = None
    """Memory budget of one job, which decides how the seeds are split into jobs when OUT is
    created (default: 60% of this machine's RAM)."""
    checkpoint_minutes: float = 5.0
    """Minimum time between two checkpoints of a training job."""
    quiet: bool = False
    """No progress output (the table is still printed)."""
    maddpg_from: Annotated[Optional[Path], tyro.conf.DisallowNone] = None
    """A reproduction whose finished MADDPG stages (and so deltas) to copy instead of training
    them: MADDPG does not depend on RC-MADDPG's settings, so another method can be compared with
    the same MADDPG runs. Its scenarios' MADDPG must have this command's seeds, episodes,
    training settings and evaluation (checked)."""


# An option of ``reproduce`` that replaces the preset's value only when given.
T = TypeVar("T")
Override = Annotated[Optional[T], tyro.conf.DisallowNone, tyro.conf.arg(help_behavior_hint="(default: the preset's)")]
# A task's name: a built-in one (Task) or a JaxMARL MPE task's, jaxmarl:NAME
TaskName = Annotated[Optional[str], tyro.conf.DisallowNone,
                     tyro.conf.arg(metavar="{" + ",".join(typing.get_args(Task)) + f",{PREFIX}NAME}}",
                                   help_behavior_hint="(default: the preset's, keepaway)")]


def reproduce(
    preset: Preset,
    out: Path,
    scenarios: Override[tuple[str, ...]] = None,
    seed: Override[int] = None,
    task: TaskName = None,
    obstacles: Override[int] = None,
    seeds: Override[int] = None,
    episodes: Override[int] = None,
    methods: Override[tuple[Method, ...]] = None,
    bootstrap_at_time_limit: Override[bool] = None,
    constraint: Override[Constraint] = None,
    variance_critic: Override[VarianceCritic] = None,
    actor_variance: Override[ActorTerm] = None,
    term_states: Override[int] = None,
    term_rollouts: Override[int] = None,
    variance_estimate: Override[Estimate] = None,
    multiplier: Override[Multiplier] = None,
    lr_lambda: Override[float] = None,
    variance_ema: Override[float] = None,
    lambda_init: Override[tuple[float, float]] = None,
    margin: Override[float] = None,
    lambda_max: Override[float] = None,
    schedule: Override[Schedule] = None,
    decay_updates: Override[int] = None,
    multiplier_delay: Override[int] = None,
    buffer_size: Override[int] = None,
    warmup: Override[int] = None,
    batch_size: Override[int] = None,
    hidden: Override[int] = None,
    train_every: Override[int] = None,
    eval_episodes: Override[int] = None,
    eval_start_states: Override[int] = None,
    eval_rollouts: Override[int] = None,
    eval_continuing_steps: Override[int] = None,
    control: Override[bool] = None,
    delta_from: Annotated[Optional[Path], tyro.conf.DisallowNone] = None,
    run: Annotated[HowToRun, tyro.conf.arg(name="")] = HowToRun(),
) -> None:
    """The paper's protocol end to end (docs/algorithm.md, "Protocol"): MADDPG, delta, RC-MADDPG, Table 1.

    Resumable: rerun the same command to continue or skip finished work. Every setting
    is recorded in OUT/protocol.json; another setting on the same OUT is refused.
    Presets: paper = 1,1 1,2 2,1 2,2 x 30 seeds x 60,000 episodes, the project's method
    (noise) with its control and the paper's mechanism as written (literal) beside it,
    evaluation 1000 episodes and S=24,000 x K=8; demo = 1,1 x 3 seeds x 10,000 episodes,
    the method and its control, the same evaluation (a few minutes on a 2-core CPU); tiny =
    seconds, for tests. The first method gets a control with its multiplier held at 0
    (--no-control skips it). A risk option given here replaces every method's value.

    Args:
        preset: the protocol's base settings, which the other options override.
        out: the reproduction's directory (created, or continued).
        scenarios: N,M pairs (adversaries,good agents), e.g. --scenarios 1,1 2,2.
        seed: the first training seed (the seeds are seed, seed+1, ...; default 0).
        task: the environment (every preset's: keepaway; the paper's numbers are shown for Keep-Away only), or jaxmarl:NAME, a JaxMARL MPE task, whose own counts are its only scenario.
        obstacles: predator-prey's obstacles (default 2).
        seeds: training seeds per scenario and algorithm.
        episodes: training episodes per seed (both algorithms).
        methods: RC-MADDPG's methods (train --method), one stage each; the first gets the control.
        bootstrap_at_time_limit: bootstrap through the 25-step time limit (both algorithms).
        constraint: where the constraint acts, target or actor (train --constraint).
        variance_critic: RC-MADDPG's variance critic: second-moment (W - Q^2, the paper's) or direct (Sherstan et al. 2018).
        actor_variance: the actor-mode risk term (train --actor-variance): choice, step, action, pathwise or likelihood.
        term_states: fresh start states of the rollout terms pathwise and likelihood, every update.
        term_rollouts: rollouts per start state of the rollout terms.
        variance_estimate: the multiplier's Lambda_hat(s0): critic or rollout.
        multiplier: the multiplier's rule: gradient, normalised or fixed (lambda held).
        lr_lambda: the multiplier's step size b.
        variance_ema: EMA rate of the estimate before the multiplier (1 = none).
        lambda_init: where the learned multipliers start, ADV GOOD: the adversaries' and the good agents'.
        margin: the multiplier steers the training estimate to (1 - margin) delta, so that the final policies, which scatter between seeds, fall under delta.
        lambda_max: the upper end of the multipliers' range [0, lambda_max].
        schedule: RC-MADDPG's (and its control's) step sizes: constant or decay (train --help); MADDPG keeps the reference's constant steps.
        decay_updates: updates after which a decaying step has fallen by 2^p.
        multiplier_delay: updates during which the multipliers stay at lambda_init, so the policies learn to play first.
        buffer_size: replay capacity.
        warmup: frames before the first update.
        batch_size: transitions per update.
        hidden: hidden layer width of every network.
        train_every: frames between two updates.
        eval_episodes: evaluation episodes per seed (reward, total variance).
        eval_start_states: start states S of vor.
        eval_rollouts: rollouts K per start state of vor.
        eval_continuing_steps: length of the vor_continuing rollouts.
        control: also train each RC-MADDPG mode with its multiplier held at 0 (default true).
        delta_from: a reproduction of this same protocol at other seeds whose deltas to use, so that this one adds seeds to it (e.g. --seed 10 --seeds 20 after 10 seeds): riskmarl report on a folder holding both joins their seeds. Its MADDPG is still trained here, for the table.
        run: how to run it (backend, memory, checkpoints, progress), not what.
    """
    # every protocol setting given on the command line (None = the preset's); first, so locals() = the arguments
    overrides = {k: v for k, v in locals().items()
                 if k not in ("preset", "out", "run", "delta_from")}
    from riskmarl.experiments.files import check_output_dir
    from riskmarl.experiments.reproduce import reproduce as run_protocol

    check_output_dir(out)
    _print_results(run_protocol(out, preset, overrides, delta_from=delta_from, **dataclasses.asdict(run)))


def _print_results(results) -> None:
    from riskmarl.experiments.frontier import Frontier, print_frontier
    from riskmarl.experiments.report import print_report

    print_frontier(results) if isinstance(results, Frontier) else print_report(results)


def frontier(
    out: Path,
    adversaries: Annotated[Optional[int], tyro.conf.DisallowNone,
                           tyro.conf.arg(help_behavior_hint="(default: 1; a jaxmarl task's own)")] = None,
    good: Annotated[Optional[int], tyro.conf.DisallowNone,
                    tyro.conf.arg(help_behavior_hint="(default: 1; a jaxmarl task's own)")] = None,
    lambdas: Annotated[Optional[tuple[float, ...]], tyro.conf.DisallowNone, tyro.conf.arg(
        help_behavior_hint="(default: 0 1 3 10 30 100; for noise 0 0.25 0.5 1 2 4)")] = None,
    held_for: HeldFor = "all",
    preset: Preset = "demo",
    task: TaskName = None,
    obstacles: Override[int] = None,
    seed: Override[int] = None,
    seeds: Override[int] = None,
    episodes: Override[int] = None,
    methods: Override[tuple[Method, ...]] = None,
    constraint: Override[Constraint] = None,
    variance_critic: Override[VarianceCritic] = None,
    actor_variance: Override[ActorTerm] = None,
    term_states: Override[int] = None,
    term_rollouts: Override[int] = None,
    eval_episodes: Override[int] = None,
    eval_start_states: Override[int] = None,
    eval_rollouts: Override[int] = None,
    run: Annotated[HowToRun, tyro.conf.arg(name="")] = HowToRun(),
) -> None:
    """The reward-risk frontier: RC-MADDPG with its multiplier held at each of --lambdas.

    Trains MADDPG (its vor gives delta_i = half, for reference), then RC-MADDPG once per
    lambda, held fixed (for every agent, or one team with the other's at 0), all with the
    preset's settings; evaluates each and
    writes OUT/frontier.md, frontier.csv, frontier.json and plots/frontier_<NvM>_<mode>.png
    (per agent: return against vor, 95% CIs over seeds, MADDPG and delta_i marked). It tells
    for each agent the lowest vor the method reaches and what it costs: whether its bound
    is reachable at all. Resumable like reproduce; riskmarl report OUT rebuilds it.

    Args:
        out: the frontier's directory (created, or continued).
        adversaries: N, the number of adversaries.
        good: M, the number of good agents.
        lambdas: the multiplier values, one training per value (noise's lambda is the log of its inverse noise scale, so its own default).
        held_for: the agents whose multiplier is held at each value; the other team's is held at 0 (what one team's bound costs it while the other plays unconstrained).
        preset: the base settings (demo: the method at 1/6 of the paper's length; paper: the paper's length and seeds).
        task: the environment (default keepaway), or jaxmarl:NAME, a JaxMARL MPE task (its own counts: leave --adversaries and --good out).
        obstacles: predator-prey's obstacles (default 2).
        seed: the first training seed.
        seeds: training seeds per point.
        episodes: training episodes per seed.
        methods: RC-MADDPG's methods (train --method), a frontier each (default: the preset's first).
        constraint: where the constraint acts (train --constraint).
        variance_critic: RC-MADDPG's variance critic (train --variance-critic).
        actor_variance: the actor-mode risk term (train --actor-variance).
        term_states: fresh start states of the rollout terms (train --term-states).
        term_rollouts: rollouts per start state of the rollout terms (train --term-rollouts).
        eval_episodes: evaluation episodes per seed.
        eval_start_states: start states S of vor.
        eval_rollouts: rollouts K per start state of vor.
        run: how to run it, as for reproduce.
    """
    overrides = {k: v for k, v in locals().items()
                 if k not in ("out", "adversaries", "good", "lambdas", "held_for", "preset", "run")}
    from riskmarl.experiments.files import check_output_dir
    from riskmarl.experiments.reproduce import reproduce as run_protocol

    from riskmarl import envs

    if lambdas is not None and not lambdas:  # an empty frontier would mean none at all: a full reproduction
        raise UsageError("--lambdas needs at least one value, e.g. --lambdas 0 1 10")
    check_output_dir(out)
    n, m = envs.counts(task or "keepaway", adversaries, good)
    methods = methods or PRESETS[preset].methods[:1]
    lambdas = lambdas or FRONTIER_LAMBDAS.get(methods[0], FRONTIER_LAMBDAS["default"])
    overrides |= {"scenarios": (f"{n},{m}",), "frontier": tuple(lambdas), "held_for": held_for,
                  "control": False, "methods": methods}
    _print_results(run_protocol(out, preset, overrides, **dataclasses.asdict(run)))


def report(out: tyro.conf.Positional[Path], frontier: tuple[Path, ...] = ()) -> None:
    """Rebuild a reproduction's Table 1 (table1.md, table1.csv) and plots, or a frontier's tables
    and plots, from its saved results alone; or draw a training run's learning curves
    (OUT/plots/learning.png). A folder of reproductions (methods run against the same MADDPG
    with reproduce --maddpg-from) gets each one's report and one Table 1 of them all.

    Args:
        out: a directory written by riskmarl reproduce or frontier, a folder of reproductions, or a directory written by riskmarl train.
        frontier: frontiers (riskmarl frontier's OUT) to attach to a reproduction: its per-agent table then says, per agent, whether its own team's frontier reaches its bound (recorded in OUT/reachability.json, kept for later reports).
    """
    from riskmarl.experiments.files import check_output_dir
    from riskmarl.experiments.layout import CONFIG, PROTOCOL_JSON, read_protocol, reproductions_in
    from riskmarl.experiments.plots import plot_run
    from riskmarl.experiments.report import write_combined_report, write_results

    single = (out / PROTOCOL_JSON).exists() or (out / CONFIG).exists()
    combined = not single and bool(reproductions_in(out))
    if not single and not combined:
        raise UsageError(f"{out} is neither a reproduction (no {PROTOCOL_JSON}), nor a folder of reproductions, "
                         f"nor a training run (no {CONFIG})")
    check_output_dir(out, "OUT")
    if frontier and (not (out / PROTOCOL_JSON).exists() or read_protocol(out)[1].frontier):
        raise UsageError(f"--frontier attaches frontiers to a reproduction; {out} is not one")
    if frontier:
        from riskmarl.experiments.frontier import attach_frontiers

        attach_frontiers(out, list(frontier))
    if combined:
        _print_results(write_combined_report(out))
    elif (out / PROTOCOL_JSON).exists():
        _print_results(write_results(out))
    else:
        print(f"wrote {plot_run(out)}")


def demo(out: Path = Path("runs/demo")) -> None:
    """The protocol on 1v1 in minutes (reproduce --preset demo): Table 1 and its plots.

    Resumable: run it again to continue or just show the results.

    Args:
        out: the reproduction's directory.
    """
    reproduce("demo", out)


def compare(
    runs: tyro.conf.Positional[Annotated[tuple[Path, ...], tyro.conf.arg(metavar="RUN [RUN ...]")]],
    csv: Annotated[Optional[Path], tyro.conf.DisallowNone] = None,
    md: Annotated[Optional[Path], tyro.conf.DisallowNone] = None,
) -> None:
    """Evaluated runs side by side: vor, delta, the seeds within the bound, return.

    Per agent of each run: vor [95% CI], delta, the seeds within the bound by the point value
    and at 95% confidence (eval.json's satisfied and satisfied_95), and its own return; per
    run the good team's return and its cost against the first run's.

    Examples:
      riskmarl compare runs/maddpg runs/rc
      riskmarl compare results/paper/method/1v1/maddpg results/paper/method/1v1/rc-maddpg-actor
      riskmarl compare results/paper/method --md compare.md

    Args:
        runs: training runs or stages of a reproduction (folders with an eval.json), or reproductions (each evaluated stage of each scenario).
        csv: also write the figures to this new CSV file, one row per run and agent, CIs as columns.
        md: also write the two tables to this new Markdown file.
    """
    from riskmarl.experiments.tools import compare as compare_runs

    compare_runs(list(runs), csv, md)


def pool(
    out: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="OUT")]],
    repros: tyro.conf.Positional[Annotated[tuple[Path, ...], tyro.conf.arg(metavar="REPRO [REPRO ...]")]],
) -> None:
    """Pool reproductions of one protocol at disjoint seeds into a new folder with one Table 1.

    Each reproduction's results are kept (as riskmarl keep) in the new folder OUT, one
    subfolder each, and OUT gets the Table 1 that riskmarl report gives on a folder of
    reproductions: those of one protocol (reproduce --delta-from) over all their seeds,
    other methods against the same MADDPG beside them.

    Examples:
      riskmarl pool results/paper runs/paper-table/method runs/paper-table-10-29/method

    Args:
        out: the new folder (refused if it exists); a reproduction named like an earlier one gets its seeds appended (method, method-10-29).
        repros: reproductions (riskmarl reproduce's OUT).
    """
    from riskmarl.experiments.report import print_report
    from riskmarl.experiments.tools import pool as pool_reproductions

    print_report(pool_reproductions(out, list(repros)))


def keep(
    src: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="SRC")]],
    dest: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="DEST")]],
) -> None:
    """Keep a run's or reproduction's results, without checkpoints or parameters, in a new folder.

    Copies eval.json, the config, protocol and delta json, metrics.csv, tables and plots (not
    parameters, checkpoints with their replay, or raw returns): what riskmarl report and a rerun
    of reproduce continue from. DEST is made whole or not at all.

    Examples:
      riskmarl keep runs/paper-table results/paper-table

    Args:
        src: a training run, a reproduction or frontier, or a folder of them (unevaluated jobs are left out).
        dest: the new folder (refused if it exists).
    """
    from riskmarl.experiments.tools import keep as keep_results

    files = keep_results(src, dest)
    size = sum((dest / rel).stat().st_size for rel in files)
    print(f"kept {len(files)} files ({size / 2**20:.1f} MiB) of {src} in {dest}")


COMMANDS = {"train": train, "evaluate": evaluate, "render": render, "reproduce": reproduce,
            "frontier": frontier, "report": report, "demo": demo, "compare": compare, "pool": pool, "keep": keep}


# how to go on after a stop by a signal (the message before it says what was saved)
RERUN = {"train": "continue with the same command plus --resume"}


def _description(command) -> str:
    """A command's help text above its options: its docstring up to the arguments, as written."""
    return inspect.getdoc(command).split("\n\nArgs:")[0]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    name = argv[0] if argv else None
    try:
        if name in COMMANDS:  # one command's parser: its errors point to its own --help
            command = COMMANDS[name]
            tyro.cli(command, prog=f"riskmarl {name}", args=argv[1:], description=_description(command))
        else:  # --help, or no or an unknown command: the list of commands
            listed = Union[tuple(  # each with the first paragraph of its help
                Annotated[Any, tyro.conf.subcommand(n, constructor=c, description=_description(c).split("\n\n")[0])]
                for n, c in COMMANDS.items())]
            tyro.cli(listed, prog="riskmarl", args=argv, description=__doc__.split("\n\n")[0])
    except Interrupted as e:
        print(f"riskmarl: {e}; {RERUN.get(name, 'rerun the same command to continue')}", file=sys.stderr)
        return 128 + e.signum
    except (UsageError, CheckpointError) as e:  # ConfigError is a UsageError; a bug keeps its traceback
        print(f"riskmarl: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except TrainingDiverged as e:
        print(f"riskmarl: {e}", file=sys.stderr)
        return EXIT_DIVERGED
    except BrokenPipeError:  # the reader of the output left (`riskmarl reproduce --help | head`)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush is quiet too
        return 1
    except KeyboardInterrupt:  # outside training: nothing half-written is kept
        print("riskmarl: interrupted; rerun the same command to start again", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
