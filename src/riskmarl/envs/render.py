"""Pictures of the MPE tasks' states: single RGB frames and animated GIFs of episodes.

Drawn with matplotlib's Agg canvas (no display, no pyplot global state); GIFs are
written with Pillow. Everything is drawn to scale: the reset box [-1,1]^2 is the
dashed square (its corner says so), and landmarks (or obstacles) and agents are discs of
their MPE sizes in their MPE colours (the task's ``agent_size``, ``landmark_size`` and
``palette``). Each disc's label goes below, above, right or left of it, the first of these
that overlaps no other label or disc (:func:`place_labels`).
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

from riskmarl.envs.base import float_dtype
from riskmarl.envs.physics import ACTION_DIM
from riskmarl.envs.task import ParticleTask
from riskmarl.atomic import atomic_write

FRAME_PIXELS = 400
_MIN_HALF_WIDTH = 1.2  # the reset box plus a margin; widened when agents wander further
_LABEL_GAP = 0.06  # between a disc and its label, in world units
_CAPTION_ENTRIES = 4  # rewards per caption line, so that the line fits the frame
BOX_NOTE = "start box [-1,1]²"  # written at the dashed square's corner
# where a label may go: (direction from the disc's centre, alignment)
_SIDES = (((0, -1), "center", "top"), ((0, 1), "center", "bottom"), ((1, 0), "left", "center"),
          ((-1, 0), "right", "center"))


def place_labels(ax, renderer, labels: list[tuple[np.ndarray, float, str, dict]]) -> list:
    """Write each ``(centre, radius, text, text_kwargs)`` beside its disc on the first side of
    ``_SIDES`` where it overlaps no label written before it and no disc but its own (below
    it if none is free); returns the texts. The extents are the renderer's own."""
    discs = [ax.transData.transform_bbox(_disc_box(c, r)) for c, r, _, _ in labels]
    placed, texts = [], []

    def write(c, r, text, kw, side):
        (dx, dy), ha, va = side
        t = ax.text(c[0] + dx * (r + _LABEL_GAP), c[1] + dy * (r + _LABEL_GAP), text, ha=ha, va=va, **kw)
        return t, t.get_window_extent(renderer)

    for k, (c, r, text, kw) in enumerate(labels):
        for side in _SIDES:
            t, box = write(c, r, text, kw, side)
            others = placed + [d for j, d in enumerate(discs) if j != k]
            if not any(box.overlaps(o) for o in others):
                break
            t.remove()
        else:
            t, box = write(c, r, text, kw, _SIDES[0])
        placed.append(box)
        texts.append(t)
    return texts


def _disc_box(centre, radius):
    from matplotlib.transforms import Bbox

    return Bbox.from_extents(centre[0] - radius, centre[1] - radius, centre[0] + radius, centre[1] + radius)


def _extent(env: ParticleTask, agent_pos: np.ndarray, landmark_pos: np.ndarray) -> float:
    reach = max(np.abs(agent_pos).max(initial=0.0), np.abs(landmark_pos).max(initial=0.0))
    return max(_MIN_HALF_WIDTH, float(reach) + 3 * max(env.agent_size + env.landmark_size))


def render_frame(
    env: ParticleTask,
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
    goal = int(state.goal) if hasattr(state, "goal") else None  # Predator-Prey's obstacles have none
    half = _extent(env, pos, landmarks) if extent is None else extent
    n = env.n_adversaries
    agent_colors, landmark_colors = env.palette(state)

    fig = Figure(figsize=(FRAME_PIXELS / 100, FRAME_PIXELS / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.12, 0.96, 0.8))
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.add_patch(Rectangle((-1, -1), 2, 2, fill=False, ls="--", lw=0.8, ec="0.6"))
    ax.text(-1, 1 + 0.01 * half, BOX_NOTE, ha="left", va="bottom", fontsize=7, color="0.5")

    labels = []  # the agents' first: they move, so their labels keep their side more often
    names = [f"adv {i}" for i in range(n)] + [f"good {j}" for j in range(env.n_good)]
    for p, name, color, size in zip(pos, names, agent_colors, env.agent_size):
        ax.add_patch(Circle(p, size, fc=color, ec="black", lw=0.8, zorder=3))
        labels.append((p, size, name, {"fontsize": 8, "zorder": 4}))
    for k, (p, color, size) in enumerate(zip(landmarks, landmark_colors, env.landmark_size)):
        ax.add_patch(Circle(p, size, fc=color, ec="black", lw=0.8))
        if k == goal:
            ax.add_patch(Circle(p, 2.2 * size, fill=False, ec=color, lw=1.5, ls="--"))
            ax.plot(*p, marker="*", ms=7, color="white", mec="black", mew=0.5)
        labels.append((p, 2.2 * size if k == goal else size, f"L{k} goal" if k == goal else f"L{k}",
                       {"fontsize": 8, "fontweight": "bold" if k == goal else "normal", "color": color * 0.7}))
    place_labels(ax, canvas.get_renderer(), labels)

    if title is not None:
        fig.text(0.5, 0.975, title, ha="center", va="top", fontsize=9)
    caption = [] if step is None else [f"step {int(step)}/{env.max_steps}"]
    if rewards is not None:
        entries = [f"{name}: {r:+.2f}" for name, r in zip(names, np.asarray(rewards))]
        caption += ["  ".join(entries[i : i + _CAPTION_ENTRIES]) for i in range(0, len(entries), _CAPTION_ENTRIES)]
    fig.text(0.5, 0.06, "\n".join(caption), ha="center", va="center", fontsize=8, linespacing=1.4)

    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def random_policy(env: ParticleTask):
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


def rollout_states(env: ParticleTask, policy_fn, key: jax.Array, n_steps: int = 25):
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


def write_gif(env: ParticleTask, states, rewards, path, fps: int = 10, title: str | None = None) -> str:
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
    extent = _extent(env, states.agent_pos, states.landmark_pos)
    frames = []
    for i in range(n_frames):
        state = jax.tree_util.tree_map(lambda a: a[i], states)
        r = rewards[i - offset] if i >= offset else None
        frames.append(Image.fromarray(render_frame(env, state, step=state.t, rewards=r, title=title, extent=extent)))

    atomic_write(path, lambda f: frames[0].save(f, format="GIF", save_all=True, append_images=frames[1:],
                                                duration=round(1000 / fps), loop=0))
    return os.fspath(path)


def random_episode_gif(env: ParticleTask, path, seed: int = 0) -> str:
    """GIF of one episode of ``env`` under random actions; returns ``path``."""
    states, rewards = rollout_states(env, random_policy(env), jax.random.PRNGKey(seed), env.max_steps)
    title = (f"{env.title} {env.n_adversaries} adv vs {env.n_good} good, {env.dynamics}/{env.action_form}, "
             f"random actions")
    return write_gif(env, states, rewards, path, title=title)
