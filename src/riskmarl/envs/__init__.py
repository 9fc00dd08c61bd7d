"""Environments: the interface (``base.Environment``), the tasks, their PettingZoo adapter, rendering, and
the adapter of JaxMARL's MPE tasks (``jaxmarl``, imported only when one is made)."""

from __future__ import annotations

from riskmarl.envs.base import Environment
from riskmarl.envs.jaxmarl import PREFIX, JaxMARLTask, is_jaxmarl
from riskmarl.envs.keepaway import KeepAway
from riskmarl.envs.physical_deception import PhysicalDeception
from riskmarl.envs.predator_prey import PredatorPrey, PredatorPreyState
from riskmarl.envs.task import EnvState, ParticleTask
from riskmarl.errors import ConfigError

TASKS = {cls.name: cls for cls in (KeepAway, PhysicalDeception, PredatorPrey)}
"""Task name -> environment class, constructed as ``cls(n_adversaries, n_good, dynamics, action_form)``."""


def make(task: str, n_adversaries: int | None = None, n_good: int | None = None, dynamics: str = "classic",
         obstacles: int | None = None, action_form: str = "vector") -> Environment:
    """The environment of a task by name (``Config.task``); vector actions (the trainer's) by default.

    ``task`` is a name of ``TASKS`` or ``jaxmarl:<name>``, a JaxMARL MPE task
    (``riskmarl.envs.jaxmarl``), whose agent counts, physics and actions are its own: counts
    given must be its counts, ``dynamics`` does not apply to it. None counts: the task's
    defaults. ``obstacles`` is predator-prey's obstacle count (None: mpe2's default, 2); the
    other tasks have none to set.
    """
    if is_jaxmarl(task):
        return _make_jaxmarl(task, n_adversaries, n_good, obstacles, action_form)
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; allowed: {', '.join(TASKS)}, {PREFIX}<name> (a JaxMARL MPE task)")
    options = {}
    if obstacles is not None:
        if task != PredatorPrey.name:
            raise ConfigError(f"obstacles are only set in {PredatorPrey.name}, not in {task}")
        options["n_obstacles"] = obstacles
    given = {k: v for k, v in (("n_adversaries", n_adversaries), ("n_good", n_good)) if v is not None}
    return TASKS[task](**given, dynamics=dynamics, action_form=action_form, **options)


def _make_jaxmarl(task: str, n_adversaries: int | None, n_good: int | None, obstacles: int | None,
                  action_form: str) -> Environment:
    """``make`` of a JaxMARL task: refused where a given count differs from the task's own."""
    if obstacles is not None:
        raise ConfigError(f"obstacles are only set in {PredatorPrey.name}, not in {task}")
    if action_form != "vector":
        raise ConfigError(f"{task} takes vector actions (its continuous ones), not {action_form!r}")
    env = JaxMARLTask(task[len(PREFIX):])
    if n_adversaries not in (None, env.n_adversaries) or n_good not in (None, env.n_good):
        raise ConfigError(f"{task} has {env.n_adversaries} adversaries and {env.n_good} good agents "
                          f"({', '.join(env.agent_names)}), counts of its own; got {n_adversaries} and {n_good}: "
                          f"leave --adversaries and --good out, or give --adversaries {env.n_adversaries} "
                          f"--good {env.n_good}")
    return env


def counts(task: str, n_adversaries: int | None = None, n_good: int | None = None) -> tuple[int, int]:
    """(N adversaries, M good agents) of a task: a JaxMARL task's own (ConfigError where a given one
    differs), else those given, None meaning 1."""
    if is_jaxmarl(task):
        env = make(task, n_adversaries, n_good)
        return env.n_adversaries, env.n_good
    return (1 if n_adversaries is None else n_adversaries), (1 if n_good is None else n_good)


def title(task: str) -> str:
    """A task's name in titles (``Keep-Away``, ``JaxMARL MPE_simple_spread_v3``), without making it."""
    return f"JaxMARL {task[len(PREFIX):]}" if is_jaxmarl(task) else TASKS[task].title


__all__ = ["PREFIX", "TASKS", "EnvState", "Environment", "JaxMARLTask", "KeepAway", "ParticleTask", "PhysicalDeception",
           "PredatorPrey", "PredatorPreyState", "counts", "is_jaxmarl", "make", "title"]
