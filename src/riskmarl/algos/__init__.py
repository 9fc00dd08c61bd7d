"""Algorithms: the configuration and its methods, the MADDPG trainer and its plug-ins (action
heads, risk measures, multiplier rules, actor terms), networks and the replay buffer.

The experiments layer builds a trainer with ``make`` and calls only what ``base.Algorithm``
names; a second algorithm is one module here and one entry of ``ALGORITHMS``.
"""

from riskmarl.algos.base import Algorithm
from riskmarl.algos.config import Config
from riskmarl.algos.maddpg import RunState, Trainer
from riskmarl.envs.base import Environment

ALGORITHMS = {"maddpg": Trainer, "rc-maddpg": Trainer}
"""``Config.algo`` -> the trainer class: RC-MADDPG is MADDPG's trainer with its risk part."""


def make(config: Config, env: Environment | None = None) -> Algorithm:
    """The trainer of ``config`` (in ``env``, default the config's task)."""
    return ALGORITHMS[config.algo](config, env)


__all__ = ["ALGORITHMS", "Algorithm", "Config", "RunState", "Trainer", "make"]
