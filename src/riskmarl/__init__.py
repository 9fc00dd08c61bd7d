"""riskmarl: risk-averse multi-agent RL (RC-MADDPG) on MPE Keep-Away, Physical Deception and Predator-Prey, in JAX."""

from riskmarl.envs import KeepAway, PhysicalDeception, PredatorPrey

__all__ = ["KeepAway", "PhysicalDeception", "PredatorPrey"]
__version__ = "0.3.0"
