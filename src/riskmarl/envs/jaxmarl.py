"""JaxMARL's MPE tasks as riskmarl environments: ``--task jaxmarl:<name>``, ``envs.make("jaxmarl:<name>")``.

An adapter from JaxMARL's ``MultiAgentEnv`` to ``riskmarl.envs.base.Environment``, so that a
task of the JaxMARL package (``pip install 'riskmarl[jaxmarl]'``; imported only here, only when
such a task is made) trains and evaluates like a built-in one:

- agents in riskmarl's order, JaxMARL's adversaries first (its ``adversaries`` and ``leader``
  names, each group in JaxMARL's own order), then the others; agent-keyed observations and
  rewards become tuples and (A,) arrays, a joint action (A, action_dim) becomes its dict;
- the task's continuous actions (``action_type="Continuous"``, a 5-vector in [0, 1]^5 for a
  moving agent); where agents' action sizes differ, ``action_dim`` is the largest and each agent
  reads the first entries of its vector;
- episodes of the task's ``max_steps`` (25), truncated, never terminated;
- a state that is JaxMARL's plus the rewards of arriving in it and ``t``: JaxMARL computes rewards
  inside its step, while the trainer recomputes them from stored states (``rewards(state)``).

The trainer's replay stores states and joint actions and recomputes each transition with
``physics_step``, which runs JaxMARL's ``step_env`` with a fixed key. That is right only if the
task's step does not depend on its key: the adapter checks it when made and refuses a task whose
step differs between keys (ConfigError), as it refuses a name that is not an MPE task of JaxMARL.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import unittest.mock
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.envs.base import AutoReset, float_dtype
from riskmarl.errors import ConfigError

PREFIX = "jaxmarl:"
INSTALL = "pip install 'riskmarl[jaxmarl]'"
CONTINUOUS = "Continuous"  # JaxMARL's MPE action_type of continuous actions
STEP_KEY = 0  # the seed of the key physics_step gives JaxMARL's step: any does, the step is checked not to read it
CHECK_STATES, CHECK_STEPS = 8, 3  # the determinism check: start states, and steps from each


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JaxMARLState:
    """A JaxMARL task's state as riskmarl's environments have it (a pytree)."""

    inner: Any  # JaxMARL's own state
    reward: jax.Array  # (A,) every agent's reward on arriving in ``inner``, riskmarl's order; 0 at reset
    t: jax.Array  # () int32, steps taken in this episode


def is_jaxmarl(task: str) -> bool:
    """Whether ``task`` names a JaxMARL task (``jaxmarl:<name>``)."""
    return isinstance(task, str) and task.startswith(PREFIX)


@functools.lru_cache(maxsize=None)
def jaxmarl_env(name: str):
    """JaxMARL's environment ``name`` with continuous actions, one object per name (so that adapters of
    the same name are equal), or ConfigError for a name that is not an MPE task of JaxMARL."""
    streams = sys.stdout, sys.stderr
    try:
        with unittest.mock.patch("builtins.print"):  # it prints its search for optional submodules
            import jaxmarl
    except ImportError:
        raise ConfigError(f"--task {PREFIX}{name} needs the JaxMARL package: {INSTALL}") from None
    finally:  # its import of mabrax resets them to sys.__stdout__ and sys.__stderr__, a caller's redirection lost
        sys.stdout, sys.stderr = streams
    from jaxmarl.environments.mpe.simple import SimpleMPE

    mpe = [n for n in jaxmarl.registration.registered_envs if n.startswith("MPE_")]
    if name not in jaxmarl.registration.registered_envs:
        raise ConfigError(f"unknown JaxMARL task {name!r}; its MPE tasks: {', '.join(mpe)}")
    if name not in mpe:
        raise ConfigError(f"{PREFIX}{name} is not one of JaxMARL's MPE tasks, the only ones riskmarl trains "
                          f"(continuous actions, fixed-length episodes): {', '.join(mpe)}")
    try:
        env = jaxmarl.make(name, action_type=CONTINUOUS)
    except TypeError:  # the facmac tasks set their own (continuous) actions and take no action_type
        env = jaxmarl.make(name)
    if not isinstance(env, SimpleMPE):
        raise ConfigError(f"{PREFIX}{name} is not one of JaxMARL's MPE tasks: {', '.join(mpe)}")
    return env


@dataclasses.dataclass(frozen=True)
class JaxMARLTask(AutoReset):
    """JaxMARL's MPE task ``env_name`` (e.g. ``MPE_simple_spread_v3``) behind riskmarl's
    ``Environment`` interface (the module's docstring). Its agent counts are the task's own;
    made only if its step is deterministic given the state and joint action. ``step`` and
    ``step_to`` are every task's (``base.AutoReset``)."""

    env_name: str
    deterministic = True  # checked when made (``check_deterministic``)

    def __post_init__(self):
        env = self.env  # first: it checks the name, and imports JaxMARL
        from jaxmarl.environments.spaces import Box

        for agent in self.agent_names:
            space = env.action_space(agent)
            if not isinstance(space, Box) or len(space.shape) != 1:
                raise ConfigError(f"{self.name}: agent {agent} has no continuous action vector ({space!r}); riskmarl's "
                                  "actors take continuous actions")
        check_deterministic(self)

    # ---------------------------------------------------------------- names and sizes
    @property
    def name(self) -> str:
        return PREFIX + self.env_name

    @property
    def title(self) -> str:
        return f"JaxMARL {self.env_name}"

    @property
    def env(self):
        """JaxMARL's environment object."""
        return jaxmarl_env(self.env_name)

    @functools.cached_property
    def adversaries(self) -> frozenset[str]:
        """The names JaxMARL calls adversaries: its ``adversaries`` and ``leader`` (simple_world_comm's)."""
        return (frozenset(getattr(self.env, "adversaries", ())) | {getattr(self.env, "leader", None)}) - {None}

    @functools.cached_property
    def agent_names(self) -> tuple[str, ...]:
        """JaxMARL's agent names, its adversaries first, each group in JaxMARL's order."""
        agents = list(self.env.agents)
        return tuple([a for a in agents if a in self.adversaries] + [a for a in agents if a not in self.adversaries])

    @property
    def n_adversaries(self) -> int:
        return len(self.adversaries)

    @property
    def n_good(self) -> int:
        return self.n_agents - self.n_adversaries

    @property
    def n_agents(self) -> int:
        return len(self.agent_names)

    @property
    def max_steps(self) -> int:
        return int(self.env.max_steps)

    @functools.cached_property
    def action_dims(self) -> tuple[int, ...]:
        """Every agent's own action size, riskmarl's order."""
        return tuple(int(self.env.action_space(a).shape[0]) for a in self.agent_names)

    @property
    def action_dim(self) -> int:
        return max(self.action_dims)

    @functools.cached_property
    def obs_dims(self) -> tuple[int, ...]:
        """Observation sizes as the task computes them (not its declared spaces, which
        SimplePushMPE gets wrong for more than 2 agents)."""
        shapes = jax.eval_shape(lambda k: self.reset(k)[0], jax.random.PRNGKey(0))
        return tuple(int(s.shape[0]) for s in shapes)

    # ---------------------------------------------------------------- state
    def reset_state(self, key: jax.Array) -> JaxMARLState:
        """JaxMARL's start state drawn with ``key`` (its own reset distribution)."""
        _, inner = self.env.reset(key)
        inner = jax.tree_util.tree_map(lambda x: jnp.asarray(x, x.dtype), inner)  # strong types, as a step keeps
        return JaxMARLState(inner, jnp.zeros((self.n_agents,), float_dtype()), jnp.zeros((), jnp.int32))

    def reset(self, key: jax.Array) -> tuple[tuple[jax.Array, ...], JaxMARLState]:
        state = self.reset_state(key)
        return self.observations(state), state

    def observations(self, state: JaxMARLState) -> tuple[jax.Array, ...]:
        obs = self.env.get_obs(state.inner)
        return tuple(obs[a].astype(float_dtype()) for a in self.agent_names)

    def rewards(self, state: JaxMARLState) -> jax.Array:
        return state.reward

    def physics_step(self, state: JaxMARLState, actions: jax.Array) -> JaxMARLState:
        """JaxMARL's ``step_env`` (no reset) of the joint action (A, action_dim), riskmarl's order;
        its observations are left to ``observations`` (unused outputs cost nothing under jit)."""
        actions = jnp.asarray(actions)
        if actions.shape != (self.n_agents, self.action_dim):
            raise ValueError(f"actions must have shape ({self.n_agents}, {self.action_dim}) (a vector per agent, "
                             f"{self.name}), got {actions.shape}")
        inner, reward = self.jaxmarl_step(jax.random.PRNGKey(STEP_KEY), state.inner, actions)
        return JaxMARLState(inner, reward, state.t + 1)

    def jaxmarl_step(self, key: jax.Array, inner, actions: jax.Array):
        """(JaxMARL's next state, the rewards (A,)) of its ``step_env`` with ``key``. The state keeps
        its leaves' types (JaxMARL's step returns a weakly typed ``done``), so that it is a loop carry."""
        joint = {a: actions[i, :d] for i, (a, d) in enumerate(zip(self.agent_names, self.action_dims))}
        _, new, reward, _, _ = self.env.step_env(key, inner, joint)
        new = jax.tree_util.tree_map(lambda x, old: jnp.asarray(x, old.dtype), new, inner)
        return new, jnp.stack([reward[a] for a in self.agent_names]).astype(float_dtype())


@functools.lru_cache(maxsize=None)
def check_deterministic(task: JaxMARLTask) -> None:
    """ConfigError unless JaxMARL's step of ``task`` gives the same state and rewards with two
    different keys, from ``CHECK_STATES`` start states and ``CHECK_STEPS`` random joint actions each
    (once per task and process, in one compiled program)."""

    def differs(seed, actions):
        inner = task.reset_state(jax.random.PRNGKey(seed)).inner

        def step(inner, a):
            (next_a, reward_a), (next_b, reward_b) = (task.jaxmarl_step(jax.random.PRNGKey(k), inner, a) for k in (1, 2))
            pairs = zip(jax.tree_util.tree_leaves((next_a, reward_a)), jax.tree_util.tree_leaves((next_b, reward_b)))
            return next_a, jnp.stack([jnp.any((x != y) & ~(jnp.isnan(x) & jnp.isnan(y))) for x, y in pairs]).any()

        return jax.lax.scan(step, inner, actions)[1].any()

    actions = np.random.default_rng(0).uniform(size=(CHECK_STATES, CHECK_STEPS, task.n_agents, task.action_dim))
    if bool(jax.jit(jax.vmap(differs))(np.arange(CHECK_STATES), actions.astype(float_dtype())).any()):
        raise ConfigError(f"{task.name}'s step is random given the state and joint action (its result depends on "
                          "its key), and riskmarl's trainer recomputes transitions from stored states and actions: "
                          "it trains only tasks that are deterministic given them")
