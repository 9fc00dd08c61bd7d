"""riskmarl: risk-averse multi-agent RL (RC-MADDPG) on MPE Keep-Away, in JAX."""

from riskmarl.envs import KeepAway

__all__ = ["KeepAway"]
__version__ = "0.2.0"
