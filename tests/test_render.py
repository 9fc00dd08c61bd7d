"""Frames and GIFs of the tasks' episodes."""

import jax
import numpy as np
import pytest
from PIL import Image, ImageSequence

from riskmarl.envs import PhysicalDeception, PredatorPrey
from riskmarl.envs.keepaway import KeepAway
from riskmarl.envs.physics import ACTION_DIM
from riskmarl.envs.render import random_episode_gif, random_policy, render_frame, rollout_states, write_gif


def test_render_frame():
    env = KeepAway(2, 1)
    state = env.reset_state(jax.random.PRNGKey(0))
    frame = render_frame(env, state, step=0, rewards=np.zeros(3), title="t")
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20
    # an agent far outside the reset box widens the view instead of vanishing
    far = env.make_state([[3.0, 0.0], [0.0, 0.0], [0.5, 0.5]], state.landmark_pos, state.goal)
    assert not np.array_equal(render_frame(env, far), render_frame(env, far, extent=1.2))


@pytest.mark.parametrize("env", [PhysicalDeception(1, 3, "mpe2"), PredatorPrey(2, 2, n_obstacles=3)], ids=lambda e: e.name)
def test_render_frame_of_each_task(env):
    """Every entity in its own colour, drawn to its own size (a prey's disc is smaller than an
    adversary's, an obstacle's larger)."""
    goal = (1,) if isinstance(env, PhysicalDeception) else ()
    state = env.make_state([[-0.8 + 0.5 * i, 0.6] for i in range(env.n_agents)],
                           [[-0.6 + 0.6 * k, -0.5] for k in range(env.n_landmarks)], *goal)
    frame = render_frame(env, state)
    colours, counts = np.unique(frame.reshape(-1, 3), axis=0, return_counts=True)
    area = {tuple(c): n for c, n in zip(colours, counts)}
    agents, landmarks = env.palette(state)
    pixels = lambda c: area.get(tuple(np.round(np.asarray(c) * 255).astype(np.uint8)), 0)  # noqa: E731
    for c in [*agents, *landmarks]:
        assert pixels(c) > 50, c
    if isinstance(env, PredatorPrey):  # 2 adversaries of radius 0.075, 2 prey of 0.05, 3 obstacles of 0.2
        ratio = pixels(agents[0]) / pixels(agents[-1])
        assert 1.5 < ratio < 3.0 and pixels(landmarks[0]) / pixels(agents[0]) > 10


@pytest.mark.parametrize("dynamics,action_form", [("classic", "vector"), ("mpe2", "vector"), ("mpe2", "discrete")])
def test_random_policy_actions_are_valid(dynamics, action_form):
    env = KeepAway(1, 2, dynamics=dynamics, action_form=action_form)
    a = np.asarray(random_policy(env)(jax.random.PRNGKey(1), None))
    assert a.shape == env.action_shape
    if action_form == "discrete":
        assert np.issubdtype(a.dtype, np.integer) and a.min() >= 0 and a.max() < ACTION_DIM
    else:
        assert a.min() >= 0 and a.max() <= 1
    if dynamics == "classic":
        np.testing.assert_allclose(a.sum(-1), 1.0, rtol=1e-6)


def test_rollout_states():
    env = KeepAway(1, 1, dynamics="mpe2", action_form="discrete")
    states, rewards = rollout_states(env, random_policy(env), jax.random.PRNGKey(2), n_steps=5)
    assert states.agent_pos.shape == (6, 2, 2) and rewards.shape == (5, 2)
    np.testing.assert_array_equal(states.t, np.arange(6))
    last = jax.tree_util.tree_map(lambda a: a[-1], states)
    np.testing.assert_allclose(rewards[-1], env.rewards(last))


def test_gif(tmp_path):
    path = random_episode_gif(KeepAway(2, 2), tmp_path / "episode.gif", seed=0)
    assert str(path).endswith("episode.gif")
    assert list(tmp_path.iterdir()) == [tmp_path / "episode.gif"]  # no temp file left behind
    with Image.open(path) as im:
        assert im.format == "GIF" and im.is_animated and im.n_frames in (25, 26)
        assert im.info.get("loop") == 0
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
    assert frames[0].shape == (400, 400, 3)
    assert not np.array_equal(frames[0], frames[-1])
    assert (tmp_path / "episode.gif").stat().st_size < 2_000_000


def test_write_gif_checks_lengths(tmp_path):
    env = KeepAway()
    states = env.make_state(np.zeros((4, 2, 2)), np.zeros((4, 2, 2)), np.zeros(4, int))
    with pytest.raises(ValueError):
        write_gif(env, states, np.zeros((2, 2)), tmp_path / "x.gif")


def test_labels_overlap_no_other_label_or_disc():
    """Predator-Prey's "L1" sat under "adv 0" when the adversary passed just below the obstacle."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from riskmarl.envs.render import _disc_box, place_labels

    fig = Figure(figsize=(4, 4), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.12, 0.96, 0.8))
    ax.set_xlim(-1.2, 1.2)
    ax.set_ylim(-1.2, 1.2)
    discs = [(np.array([-0.3, 0.15]), 0.075, "adv 0"), (np.array([-0.3, 0.45]), 0.2, "L1"),
             (np.array([0.5, 0.5]), 0.05, "good 0"), (np.array([0.5, 0.62]), 0.05, "good 1")]
    texts = place_labels(ax, canvas.get_renderer(), [(c, r, t, {"fontsize": 8}) for c, r, t in discs])
    renderer = canvas.get_renderer()
    boxes = [t.get_window_extent(renderer) for t in texts]
    for i, box in enumerate(boxes):
        assert not any(box.overlaps(b) for b in boxes[i + 1:]), texts[i].get_text()
        assert not any(box.overlaps(ax.transData.transform_bbox(_disc_box(c, r)))
                       for j, (c, r, _) in enumerate(discs) if j != i), texts[i].get_text()


def test_the_dashed_box_is_named():
    from riskmarl.envs.render import BOX_NOTE

    env = PredatorPrey(1, 1)
    state = env.make_state([[0.5, -0.5], [0.6, -0.6]], [[0.5, 0.0], [-0.5, -0.5]])
    frame = render_frame(env, state, extent=1.2)  # the box's top-left corner at about (row 59, column 67)
    assert "start box" in BOX_NOTE and (frame[44:56, 66:150] < 200).any()  # its words above that corner
