"""The particle physics every MPE task shares, as pure JAX functions (docs/environment.md).

One step of an MPE world (openai's ``multiagent/core.py``, mpe2's ``_mpe_utils/core.py``):
decode each agent's action into a control force (``action_force``), add the soft contact
forces (``contact_forces``), integrate with damping and an optional speed limit
(``integrate``). The two ``dynamics`` differ only in the integration order and in how an
action vector is read; the tasks (Keep-Away, Physical Deception, Predator-Prey) differ in
sizes, accelerations, speed limits and which entities collide, all arguments here.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.envs.base import float_dtype

DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 100.0
CONTACT_MARGIN = 1e-3
MASS = 1.0
SENSITIVITY = 5.0  # the control force per unit action where a scenario sets no ``accel``
ACTION_DIM = 5

DYNAMICS = ("classic", "mpe2")
ACTION_FORMS = {"classic": ("vector",), "mpe2": ("vector", "discrete")}

# mpe2's discrete actions: [noop, -x, +x, -y, +y]
_MPE2_DISCRETE_U = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.float64)

Dynamics = Literal["classic", "mpe2"]
ActionForm = Literal["vector", "discrete"]


def decode_actions(actions: jax.Array, dynamics: str, action_form: str) -> jax.Array:
    """Each agent's unit control u_i, (A, 2), in the float dtype: the action decoding of openai's
    ``MultiAgentEnv._set_action`` (classic) and mpe2's ``SimpleEnv._set_action``.

    classic vector: u = (a1 - a2, a3 - a4), after casting to the float dtype. mpe2 vector
    (continuous): u = (a2 - a1, a4 - a3), the differences taken in the action's own dtype
    (float32, as mpe2's Box gives them), then cast. discrete (mpe2): k -> the table above.
    """
    dtype = float_dtype()
    if action_form == "discrete":
        return jnp.asarray(_MPE2_DISCRETE_U, dtype)[actions]
    if dynamics == "classic":
        a = actions.astype(dtype)
        return jnp.stack([a[:, 1] - a[:, 2], a[:, 3] - a[:, 4]], axis=-1)
    u = jnp.stack([actions[:, 2] - actions[:, 1], actions[:, 4] - actions[:, 3]], axis=-1)
    return u.astype(dtype)


def pair_force(delta: jax.Array, dist_min: float) -> jax.Array:
    """The soft contact force on entity a from entity b, delta = p_a - p_b (``World.get_collision_force``):
    100 * delta/d * k*softplus(-(d - dist_min)/k), k = 1e-3, d = |delta|, dist_min = size_a + size_b.

    At d == 0 the direction is undefined: the references produce NaN there; here the pair
    exerts no force, and the square root reads 1 so that gradients stay finite too.
    """
    k = CONTACT_MARGIN
    dist2 = delta[0] ** 2 + delta[1] ** 2
    apart = dist2 > 0
    dist = jnp.sqrt(jnp.where(apart, dist2, 1.0))
    pen = k * jnp.logaddexp(0.0, -(dist - dist_min) / k)
    return jnp.where(apart, CONTACT_FORCE * delta / dist * pen, 0.0)


def contact_forces(agent_pos: jax.Array, agent_size: tuple[float, ...], obstacle_pos: jax.Array | None = None,
                   obstacle_size: tuple[float, ...] = ()) -> jax.Array:
    """Sum of the contact forces on every agent, (A, 2) (``World.apply_environment_force``).

    Every pair of agents collides (a gets +f, b gets -f); every agent collides with every
    obstacle, which never moves (only the agent gets +f). Pairs are visited in the
    references' order: entities are the agents, then the obstacles, pairs (a, b) with a < b.
    """
    n = agent_pos.shape[0]
    force = [jnp.zeros_like(agent_pos[0])] * n
    # one pair at a time, in the reference's order: XLA CPU computes (A, A, 2)
    # tensors with size-2 minor axes and their reductions an order of magnitude slower
    for a in range(n):
        for b in range(a + 1, n):
            f = pair_force(agent_pos[a] - agent_pos[b], agent_size[a] + agent_size[b])
            force[a] = force[a] + f
            force[b] = force[b] - f
        for m, size in enumerate(obstacle_size):
            force[a] = force[a] + pair_force(agent_pos[a] - obstacle_pos[m], agent_size[a] + size)
    return jnp.stack(force)


def limit_speed(vel: jax.Array, max_speed: tuple[float, ...]) -> jax.Array:
    """Every agent's velocity scaled back to its ``max_speed`` where it is faster (strictly):
    v <- v / |v| * max_speed (the references' ``integrate_state``)."""
    limit = jnp.asarray(max_speed, vel.dtype)
    speed = jnp.sqrt(vel[:, 0] ** 2 + vel[:, 1] ** 2)
    over = speed > limit
    scaled = vel / jnp.where(over, speed, 1.0)[:, None] * limit[:, None]
    return jnp.where(over[:, None], scaled, vel)


def integrate(pos: jax.Array, vel: jax.Array, force: jax.Array, dynamics: str,
              max_speed: tuple[float, ...] | None = None) -> tuple[jax.Array, jax.Array]:
    """One step of ``World.integrate_state``: v <- v (1 - 0.25) + F/m dt, the speed limit (if any),
    and p <- p + v dt. ``classic`` (openai) updates the velocity first, so the new velocity
    moves the agent in the same step (semi-implicit Euler); ``mpe2`` moves the agent with the
    old velocity first (explicit Euler)."""
    decay = 1.0 - DAMPING

    def new_velocity(vel):
        vel = vel * decay + force / MASS * DT
        return vel if max_speed is None else limit_speed(vel, max_speed)

    if dynamics == "classic":
        vel = new_velocity(vel)
        return pos + vel * DT, vel
    return pos + vel * DT, new_velocity(vel)


def distance(delta: jax.Array) -> jax.Array:
    """|delta| over the last axis of size 2, as the references write it: sqrt(dx^2 + dy^2)."""
    return jnp.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)


def landmarks_relative(landmark_pos: jax.Array, pos: jax.Array) -> jax.Array:
    """Every landmark's position relative to every agent, (A, 2L): row i is landmark l - agent i
    for l = 0..L-1."""
    rel = landmark_pos[None, :, :] - pos[:, None, :]
    return rel.reshape(pos.shape[0], 2 * landmark_pos.shape[0])


def others_relative(pos: jax.Array, i: int) -> jax.Array:
    """Every other agent's position relative to agent i, world order with i skipped, (2 (A-1),)."""
    return jnp.concatenate([pos[j] - pos[i] for j in range(pos.shape[0]) if j != i])
