"""Environments: the interface (``base.Environment``), the tasks, their PettingZoo adapter and rendering."""

from __future__ import annotations

from riskmarl.envs.base import Environment
from riskmarl.envs.keepaway import KeepAway
from riskmarl.envs.physical_deception import PhysicalDeception
from riskmarl.envs.predator_prey import PredatorPrey, PredatorPreyState
from riskmarl.envs.task import EnvState, ParticleTask
from riskmarl.errors import ConfigError

TASKS = {cls.name: cls for cls in (KeepAway, PhysicalDeception, PredatorPrey)}
"""Task name -> environment class, constructed as ``cls(n_adversaries, n_good, dynamics, action_form)``."""


def make(task: str, n_adversaries: int, n_good: int, dynamics: str = "classic", obstacles: int | None = None,
         action_form: str = "vector") -> Environment:
    """The environment of a task by name (``Config.task``); vector actions (the trainer's) by default.

    ``obstacles`` is predator-prey's obstacle count (None: mpe2's default, 2); the other tasks
    have none to set.
    """
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; allowed: {', '.join(TASKS)}")
    options = {}
    if obstacles is not None:
        if task != PredatorPrey.name:
            raise ConfigError(f"obstacles are only set in {PredatorPrey.name}, not in {task}")
        options["n_obstacles"] = obstacles
    return TASKS[task](n_adversaries, n_good, dynamics, action_form, **options)


__all__ = ["TASKS", "EnvState", "Environment", "KeepAway", "ParticleTask", "PhysicalDeception", "PredatorPrey",
           "PredatorPreyState", "make"]
