"""What the experiments layer needs of an algorithm: the seam between ``algos`` and ``experiments``.

Training, checkpoints, evaluation and rendering call nothing else of a trainer, so a second
algorithm (a TD3-style MADDPG, a Lagrangian MAPPO) is one new module in ``algos/`` that
implements ``Algorithm`` and one entry of ``ALGORITHMS`` (docs/algorithm.md, "Adding an
algorithm").
"""

from __future__ import annotations

from typing import Literal, Protocol

import jax

from riskmarl.envs.base import Environment


class Algorithm(Protocol):
    """A trainer of one configuration: pure functions of its run state, vmapped over seeds."""

    cfg: object
    """The resolved configuration (``Config.resolved``)."""
    env: Environment
    """The environment it trains in."""
    T: int
    """The episode length."""
    total_rounds: int
    """Rounds (``train_every`` frames and one update) of the whole run."""
    delta: jax.Array
    """(A,) the bounds (zeros without a constraint)."""
    critic_names: tuple[str, ...]
    """The critics it learns (``"moment"`` among them: ``state_variance`` is defined)."""

    def init(self, seed: jax.Array):
        """One seed's run state: a dataclass pytree with at least ``actors`` (the policies read
        them), ``critics`` (a dict; ``state_variance`` reads them), ``episode_return`` (A,) and
        ``replay`` (a ``replay.Replay``, or None: checkpoints keep its filled part)."""

    def train_chunk(self, runs, frame: jax.Array, n_rounds: int):
        """``n_rounds`` rounds for all seeds (vmapped run states): (runs, frame, per-round metrics)."""

    def policy(self, actors, obs, key, mode: Literal["sample", "argmax"]):
        """The joint action (..., A, action_dim) and the actors' raw outputs."""

    def rollout(self, actors, state, key, n_steps: int, mode: Literal["sample", "argmax"]):
        """One rollout from ``state``: the episode's discounted and undiscounted returns and the
        whole rollout's discounted return, each (A,)."""

    def state_variance(self, critics, actors, obs, t, key):
        """The critics' variance of return at each state, (A, *batch): evaluation's ``vor_critic``."""
