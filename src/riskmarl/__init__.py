"""riskmarl: risk-averse multi-agent RL (RC-MADDPG) on MPE Keep-Away, in JAX."""

from riskmarl.keepaway import EnvState, KeepAway

__all__ = ["EnvState", "KeepAway"]
__version__ = "0.1.0"
