"""Algorithms: the configuration and its methods, the MADDPG trainer and its plug-ins (action
heads, risk measures, multiplier rules, actor terms), networks and the replay buffer."""

from riskmarl.algos.config import Config
from riskmarl.algos.maddpg import RunState, Trainer

__all__ = ["Config", "RunState", "Trainer"]
