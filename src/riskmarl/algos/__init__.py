"""Algorithms: the configuration, networks, replay buffer, the MADDPG trainer and its risk part."""

from riskmarl.algos.config import Config
from riskmarl.algos.maddpg import Critics, RunState, Trainer

__all__ = ["Config", "Critics", "RunState", "Trainer"]
