"""Pictures of Keep-Away states: single RGB frames and animated GIFs of episodes.

Drawn with matplotlib's Agg canvas (no display, no pyplot global state); GIFs are
written with Pillow. Everything is drawn to scale: the reset box [-1,1]^2 is the
dashed square, and landmarks and agents are discs of radius 0.05 (MPE's size).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from PIL import Image

from riskmarl.atomic import atomic_write
from riskmarl.envs.base import float_dtype
from riskmarl.envs.keepaway import ACTION_DIM, ADVERSARY_COLOR, ENTITY_SIZE, LANDMARK_COLORS, KeepAway

FRAME_PIXELS = 400
_MIN_HALF_WIDTH = 1.2  # the reset box plus a margin; widened when agents wander further


def _extent(agent_pos: np.ndarray, landmark_pos: np.ndarray) -> float:
    reach = max(np.abs(agent_pos).max(initial=0.0), np.abs(landmark_pos).max(initial=0.0))
    return max(_MIN_HALF_WIDTH, float(reach) + 3 * ENTITY_SIZE)


def render_frame(
    env: KeepAway,
    state,
    step: int | None = None,
    rewards=None,
    title: str | None = None,
    extent: float | None = None,
) -> np.ndarray:
    """Draw one (unbatched) state; returns an (H, W, 3) uint8 image.

    ``rewards`` (one per agent, world order) and ``step`` go into the caption;
    ``extent`` is the half-width of the view (default: fits every entity).
    """
    pos = np.asarray(state.agent_pos, np.float64)
    landmarks = np.asarray(state.landmark_pos, np.float64)
    goal = int(state.goal)
    half = _extent(pos, landmarks) if extent is None else extent
    n = env.n_adversaries

    fig = Figure(figsize=(FRAME_PIXELS / 100, FRAME_PIXELS / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.12, 0.96, 0.8))
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.add_patch(Rectangle((-1, -1), 2, 2, fill=False, ls="--", lw=0.8, ec="0.6"))

    label_dy = 2.2 * ENTITY_SIZE
    for k, (p, color) in enumerate(zip(landmarks, LANDMARK_COLORS)):
        ax.add_patch(Circle(p, ENTITY_SIZE, fc=color, ec="black", lw=0.8))
        if k == goal:
            ax.add_patch(Circle(p, 2.2 * ENTITY_SIZE, fill=False, ec=color, lw=1.5, ls="--"))
            ax.plot(*p, marker="*", ms=7, color="white", mec="black", mew=0.5)
        text = f"L{k} goal" if k == goal else f"L{k}"
        ax.text(p[0], p[1] - label_dy, text, ha="center", va="top", fontsize=8,
                fontweight="bold" if k == goal else "normal", color=color * 0.7)

    good_color = np.asarray(env.good_color(goal), np.float64)
    names = [f"adv {i}" for i in range(n)] + [f"good {j}" for j in range(env.n_good)]
    for i, (p, name) in enumerate(zip(pos, names)):
        color = ADVERSARY_COLOR if i < n else good_color
        ax.add_patch(Circle(p, ENTITY_SIZE, fc=color, ec="black", lw=0.8, zorder=3))
        ax.text(p[0], p[1] + label_dy, name, ha="center", va="bottom", fontsize=8, zorder=4)

    if title is not None:
        fig.text(0.5, 0.975, title, ha="center", va="top", fontsize=9)
    caption = [] if step is None else [f"step {int(step)}/{env.max_steps}"]
    if rewards is not None:
        caption.append("  ".join(f"{name}: {r:+.2f}" for name, r in zip(names, np.asarray(rewards))))
    fig.text(0.5, 0.06, "\n".join(caption), ha="center", va="center", fontsize=8, linespacing=1.4)

    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def random_policy(env: KeepAway):
    """A policy ``(key, obs) -> actions`` drawing random valid actions for ``env``'s action form.

    classic: softmax of Gumbel noise (a soft one-hot, like MADDPG's behaviour
    actions at zero logits); mpe2 vector: uniform [0,1]^5 in float32 (its Box
    dtype); discrete: uniform integers 0..4.
    """
    shape = env.action_shape
    if env.action_form == "discrete":
        return lambda key, obs: jax.random.randint(key, shape, 0, ACTION_DIM)
    if env.dynamics == "mpe2":
        return lambda key, obs: jax.random.uniform(key, shape, jnp.float32)
    return lambda key, obs: jax.nn.softmax(jax.random.gumbel(key, shape, float_dtype()), axis=-1)


def rollout_states(env: KeepAway, policy_fn, key: jax.Array, n_steps: int = 25):
    """One episode from a fresh start state, without auto-reset.

    Returns ``(states, rewards)``: ``states`` stacks n_steps + 1 states (the start
    state first), ``rewards`` has shape (n_steps, A), row t earned by step t.
    """

    @jax.jit
    def run(key):
        start_key, key = jax.random.split(key)
        start = env.reset_state(start_key)

        def body(state, k):
            state = env.physics_step(state, policy_fn(k, env.observations(state)))
            return state, (state, env.rewards(state))

        _, (states, rewards) = jax.lax.scan(body, start, jax.random.split(key, n_steps))
        states = jax.tree_util.tree_map(lambda s0, s: jnp.concatenate([s0[None], s]), start, states)
        return states, rewards

    return run(key)


def write_gif(env: KeepAway, states, rewards, path, fps: int = 10, title: str | None = None) -> str:
    """Write the stacked ``states`` as an animated GIF (looping forever) at ``path``, atomically.

    ``rewards`` has one row per state, or one fewer (as :func:`rollout_states`
    returns: the start state then has none).
    """
    states = jax.tree_util.tree_map(np.asarray, states)
    rewards = np.asarray(rewards)
    n_frames = states.agent_pos.shape[0]
    offset = n_frames - rewards.shape[0]
    if offset not in (0, 1):
        raise ValueError(f"{n_frames} states need {n_frames} or {n_frames - 1} reward rows, got {rewards.shape[0]}")
    extent = _extent(states.agent_pos, states.landmark_pos)
    frames = []
    for i in range(n_frames):
        state = jax.tree_util.tree_map(lambda a: a[i], states)
        r = rewards[i - offset] if i >= offset else None
        frames.append(Image.fromarray(render_frame(env, state, step=state.t, rewards=r, title=title, extent=extent)))

    atomic_write(path, lambda f: frames[0].save(f, format="GIF", save_all=True, append_images=frames[1:],
                                                duration=round(1000 / fps), loop=0))
    return os.fspath(path)


def random_episode_gif(n_adversaries: int, n_good: int, dynamics: str, action_form: str, path, seed: int = 0) -> str:
    """GIF of one 25-step episode under random actions; returns ``path``."""
    env = KeepAway(n_adversaries, n_good, dynamics=dynamics, action_form=action_form)
    states, rewards = rollout_states(env, random_policy(env), jax.random.PRNGKey(seed), env.max_steps)
    title = f"Keep-Away {n_adversaries} adv vs {n_good} good, {dynamics}/{action_form}, random actions"
    return write_gif(env, states, rewards, path, title=title)
