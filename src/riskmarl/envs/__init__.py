"""Environments: the interface (``base.Environment``), the tasks, their PettingZoo adapter and rendering."""

from __future__ import annotations

from riskmarl.envs.base import Environment
from riskmarl.envs.keepaway import KeepAway
from riskmarl.envs.task import EnvState
from riskmarl.errors import ConfigError

TASKS = {"keepaway": KeepAway}
"""Task name -> environment class, constructed as ``cls(n_adversaries, n_good, dynamics)``."""


def make(task: str, n_adversaries: int, n_good: int, dynamics: str = "classic") -> Environment:
    """The environment of a task by name (``Config.task``), with vector actions for the trainer."""
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; allowed: {', '.join(TASKS)}")
    return TASKS[task](n_adversaries, n_good, dynamics)


__all__ = ["TASKS", "EnvState", "Environment", "KeepAway", "make"]
