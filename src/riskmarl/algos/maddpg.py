"""MADDPG and RC-MADDPG in one trainer, readable top to bottom.

MADDPG (Lowe et al. 2017) as the openai/maddpg reference runs it, and RC-MADDPG (the
paper): MADDPG plus a risk part per agent (a variance critic, a variance-of-return
estimate and a Lagrange multiplier on the slowest timescale; docs/algorithm.md), or with
``risk="cvar"`` a CVaR constraint (a learned VaR nu and a penalised critic on Chow et al.'s
augmented state).
``algo="maddpg"`` is this trainer with the risk part switched off.

Everything a run does is a pure function of its state: ``Trainer.train_chunk`` runs
``n_rounds`` rounds (``train_every`` environment frames, then one update of every agent)
inside ``jit`` + ``lax.scan``, for all seeds at once with ``vmap``. An update is five
named steps: critic targets, critic step, actor step, multiplier step, soft target update.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax

from riskmarl import envs, prng
from riskmarl.algos import risk
from riskmarl.algos.config import Config
from riskmarl.algos.networks import mlp_above, mlp_apply, mlp_init
from riskmarl.algos.replay import Replay, replay_add, replay_init, replay_sample
from riskmarl.envs.base import Environment, float_dtype
from riskmarl.errors import ConfigError

CRITICS = ("q", "moment", "penalised")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Critics:
    """Every agent's centralised critics, one MLP per agent in each field; a field is None
    where the configuration has no such critic."""

    q: tuple
    """Q_i(x, a), the return's first moment (every algorithm)."""
    moment: tuple | None = None
    """RC-MADDPG with the variance: W_i(x, a) = E[R^2 | x, a] (``variance_critic="second-moment"``)
    or Var_i(x, a) (``"direct"``, ``"to-go"``)."""
    penalised: tuple | None = None
    """RC-MADDPG ``constraint="target"``: the Q of the penalised reward, the actor's critic (with
    the CVaR, on the augmented input [x, s_i, t / T])."""

    def map(self, fn) -> "Critics":
        """``fn`` applied to every network."""
        return Critics(**{name: None if (nets := getattr(self, name)) is None else tuple(fn(n) for n in nets)
                          for name in CRITICS})


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunState:
    """Everything one seed's run needs to continue (a pytree; vmapped over seeds)."""

    actors: tuple  # one MLP per agent
    actors_target: tuple
    critics: Critics
    critics_target: Critics
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    lam: jax.Array  # (A,) Lagrange multipliers
    pid: risk.PIDState
    variance_ema: jax.Array  # (A,) the smoothed measure the gradient multiplier sees (Lambda_hat(s0), or -CVaR_hat)
    env_state: object
    episode_return: jax.Array  # (A,) running return of the current episode
    replay: Replay
    n_updates: jax.Array  # () int32
    key: jax.Array
    nu: jax.Array | None = None  # (A,) CVaR's learned VaR variables (risk="cvar" only)
    episode_so_far: jax.Array | None = None  # (A,) the current episode's discounted return so far (cvar)


@dataclasses.dataclass(frozen=True)
class Batch:
    """A replay sample with what the update derives from it (rows on the last axis of ``r``)."""

    obs: tuple  # every agent's observation, (B, obs_dim_i)
    actions: jax.Array  # (B, A, action_dim)
    t: jax.Array  # (B,) step within the episode
    x: jax.Array  # (B, critic_in): the critics' input
    r: jax.Array  # (A, B) rewards of the transition
    obs_next: tuple
    t_next: jax.Array
    mask: jax.Array  # (B,) 0 where the return ends (no bootstrap), else 1
    so_far: jax.Array | None  # (A, B) the discounted return of the episode before the transition (cvar)


def clip_gradients(grads, max_norm: float, mode: str):
    """Clip one network's gradients to norm ``max_norm``: each variable alone (openai's
    clip_by_norm, ``per-variable``) or one norm for the network (``global``)."""
    if max_norm <= 0:
        return grads
    clip = lambda g: optax.clip_by_global_norm(max_norm).update(g, optax.EmptyState())[0]  # noqa: E731
    return clip(grads) if mode == "global" else jax.tree_util.tree_map(clip, grads)


def per_agent(x, n: int) -> list:
    """One critic input per agent: ``x`` itself where it is such a list, else ``x`` n times."""
    return x if isinstance(x, list) else [x] * n


class Trainer:
    """Pure functions of one configuration and environment: ``init``, ``collect``, ``update``,
    ``train_chunk``, and the policies and variance estimates that evaluation uses."""

    def __init__(self, config: Config, env: Environment | None = None):
        """``env``: the environment to train in; default ``envs.make`` of the config's task."""
        c = self.cfg = config.validate()
        self.env = env if env is not None else envs.make(c.task, c.adversaries, c.good, c.dynamics, c.obstacles)
        if (self.env.n_adversaries, self.env.n_agents) != (c.adversaries, c.n_agents):
            raise ConfigError(f"the environment has {self.env.n_adversaries} adversaries of {self.env.n_agents} "
                              f"agents, the configuration {c.adversaries} of {c.n_agents}")
        if not self.env.deterministic:
            raise ConfigError("the replay buffer stores states and actions alone: the trainer needs an environment "
                              "whose transitions are deterministic given the joint action")
        self.T = self.env.max_steps
        c.check_cadence(self.T)
        self.total_rounds = c.episodes * self.T // c.train_every
        self.dtype = float_dtype()
        self.action_dim = self.env.action_dim
        # the actor loss's variance term (None: plain MADDPG or target mode) and how many samples
        # of each agent's own action it takes
        self.actor_term = c.actor_variance if (c.constrained and c.constraint == "actor") else None
        self.own_samples = c.variance_samples if self.actor_term in ("state", "step") else 1
        self.actor_uses_moment = self.actor_term in ("action", "state")
        A = c.n_agents
        outputs = self.action_dim * (2 if c.gaussian_std == "learned" else 1)  # a learned std: one per dimension
        self.actor_sizes = [(d, c.hidden, c.hidden, outputs) for d in self.env.obs_dims]
        self.critic_in = sum(self.env.obs_dims) + A * self.action_dim + int(c.critic_sees_time)
        self.critic_names = (("q",) + (("moment",) if c.constrained and not c.cvar else ())
                             + (("penalised",) if self.penalised else ()))
        # CVaR's penalised critic also sees its agent's augmented state s_i and the time t / T
        self.critic_sizes = {name: (self.critic_in + (2 if c.cvar and name == "penalised" else 0),
                                    c.hidden, c.hidden, 1) for name in self.critic_names}
        self.actor_opt = optax.adam(self._rate(c.actor_lr, 0.8, c.schedule == "decay"))
        self.critic_opt = optax.adam(self._rate(c.lr_critic, 0.6, c.schedule == "decay"))
        self.delta = jnp.asarray(c.deltas() if c.constrained else np.zeros(A), self.dtype)

    @property
    def penalised(self) -> bool:
        """Target mode: the actor's critic learns the penalised reward (Algorithm 1 line 9)."""
        return self.cfg.constrained and self.cfg.constraint == "target"

    def _rate(self, base: float, power: float, decays: bool):
        """A step size: base, or when it decays the schedule n -> base / (1 + n / decay_updates)^power."""
        if not decays:
            return base
        return lambda n: base / (1.0 + n / self.cfg.decay_updates) ** power

    # ------------------------------------------------------------------ init
    def init(self, seed: jax.Array) -> RunState:
        c = self.cfg
        key = jax.random.PRNGKey(seed)
        key, k_act, k_crit, k_env = jax.random.split(key, 4)
        actors = tuple(mlp_init(k, s, self.dtype) for k, s in zip(jax.random.split(k_act, c.n_agents), self.actor_sizes))
        crit_keys = dict(zip(self.critic_names, jax.random.split(k_crit, len(self.critic_names))))
        critics = Critics(**{name: tuple(mlp_init(k, self.critic_sizes[name], self.dtype)
                                         for k in jax.random.split(crit_keys[name], c.n_agents))
                             for name in self.critic_names})
        env_state = self.env.reset_state(k_env)
        return RunState(
            actors=actors,
            actors_target=jax.tree_util.tree_map(jnp.copy, actors),  # own buffers: runs are donated
            critics=critics,
            critics_target=jax.tree_util.tree_map(jnp.copy, critics),
            actor_opt=self.actor_opt.init(actors),
            critic_opt=self.critic_opt.init(critics),
            lam=jnp.asarray(c.lambda_inits(), self.dtype),
            pid=risk.pid_init(c.n_agents, c.pid_delay, self.dtype, c.lambda_inits()),
            variance_ema=jnp.zeros((c.n_agents,), self.dtype),
            env_state=env_state,
            episode_return=jnp.zeros((c.n_agents,), self.dtype),
            replay=replay_init(env_state, (c.n_agents, self.action_dim), c.buffer_size, self.dtype, c.cvar),
            n_updates=jnp.int32(0),
            key=key,
            nu=jnp.zeros((c.n_agents,), self.dtype) if c.cvar else None,
            episode_so_far=jnp.zeros((c.n_agents,), self.dtype) if c.cvar else None,
        )

    # ------------------------------------------------------------------ policies
    def policy(self, actors, obs, key, mode: Literal["sample", "argmax"]):
        """Joint action (..., A, action_dim) of all agents from their observations.

        ``sample``: the stochastic policy's action, the behaviour action (a soft Gumbel-softmax
        sample, or the Gaussian head's mean plus its noise, clipped to [0, 1]); ``argmax``: the
        greedy one-hot (gumbel) or the mean (gaussian). Returns (actions, raw outputs).
        """
        raw = self.actor_outputs(actors, obs)
        return self.heads(raw, key, mode), raw

    @staticmethod
    def actor_outputs(actors, obs) -> list:
        """Every actor's raw output (logits, or the Gaussian head's pre-tanh mean and, learned, its
        pre-sigmoid std) on its observation."""
        return [mlp_apply(p, o) for p, o in zip(actors, obs)]

    def heads(self, raw, key, mode):
        """The joint action (..., A, action_dim) from the actors' outputs (see ``policy``)."""
        return self.heads_from_noise(raw, self.action_noise(key, raw[0].shape[:-1]), mode)

    def action_noise(self, key, batch: tuple[int, ...]):
        """The behaviour noise of every agent for ``batch`` joint actions, (*batch, A, action_dim),
        in one draw: Gumbel (gumbel head) or standard normal (gaussian head)."""
        shape = batch + (self.cfg.n_agents, self.action_dim)
        if self.cfg.action_head == "gumbel":
            return prng.gumbel(key, shape, self.dtype)
        return prng.normal(key, shape, self.dtype)

    def heads_from_noise(self, raw, noise, mode):
        """The joint action from the actors' outputs and pre-drawn ``action_noise``; ``mode`` is
        one mode for every agent or a tuple of one per agent."""
        modes = (mode,) * len(raw) if isinstance(mode, str) else mode
        return jnp.stack([self._head(out, noise[..., i, :], m) for i, (out, m) in enumerate(zip(raw, modes))], axis=-2)

    def _head(self, out, noise, mode):
        if self.cfg.action_head == "gumbel":
            if mode == "argmax":
                return jax.nn.one_hot(jnp.argmax(out, axis=-1), self.action_dim, dtype=out.dtype)
            return jax.nn.softmax(out + noise, axis=-1)
        mean, std = self.gaussian(out)
        if mode == "sample":
            return jnp.clip(mean + std * noise, 0.0, 1.0)
        return mean

    def gaussian(self, out):
        """The gaussian head's mean in [0, 1] and its noise's std: exploration_std, or learned,
        exploration_std x 2 sigmoid(output) in (0, 2 exploration_std), exploration_std at 0 (where
        logit_reg pulls it)."""
        std = self.cfg.exploration_std
        if self.cfg.gaussian_std == "learned":
            out, raw_std = jnp.split(out, 2, axis=-1)
            std = 2.0 * std * jax.nn.sigmoid(raw_std)
        return 0.5 * (jnp.tanh(out) + 1.0), std

    @property
    def ddpg_mode(self) -> str:
        """The action DDPG's critic targets and actor gradient take: the Gumbel sample (the
        reference) or the Gaussian head's mean (DDPG); wherever the policy's randomness is the
        quantity (rollouts, variance estimates, the variance terms) the trainer samples."""
        return "sample" if self.cfg.action_head == "gumbel" else "argmax"

    # ------------------------------------------------------------------ critics
    def critic_input(self, obs, actions, t):
        """The centralised critics' input [all observations, a_1..a_n (, t/T)], batch axes leading."""
        parts = [*obs, actions.reshape(actions.shape[:-2] + (-1,))]
        if self.cfg.critic_sees_time:
            time = jnp.broadcast_to(t / self.T, obs[0].shape[:-1]).astype(self.dtype)
            parts.append(time[..., None])
        return jnp.concatenate(parts, axis=-1)

    @staticmethod
    def critics_apply(critics: tuple, x):
        """Every agent's critic of one kind on the same input, or on its own where ``x`` is a
        list of one input per agent (``penalised_input``): (A, *batch)."""
        return jnp.stack([mlp_apply(critic, xi)[..., 0] for critic, xi in zip(critics, per_agent(x, len(critics)))])

    def own_action_values(self, critics: tuple, x, actions, own):
        """critic_i(x with agent i's action replaced by ``own[..., i, :]``) for every agent i, (A, *batch);
        ``x`` as in ``critics_apply``.

        The first layer is linear, so its pre-activation is the input's plus the own action's
        change times agent i's rows of the weight: the input's product is formed once and
        shared by every sample of the own action (the caller's vmap hoists it)."""
        rows = sum(self.env.obs_dims)
        out = []
        for i, (critic, xi) in enumerate(zip(critics, per_agent(x, len(critics)))):
            first, *above = critic
            w_own = first["w"][rows + self.action_dim * i : rows + self.action_dim * (i + 1)]
            base = xi @ first["w"] + first["b"]
            out.append(mlp_above(above, base + (own[..., i, :] - actions[..., i, :]) @ w_own)[..., 0])
        return jnp.stack(out)

    def choice_variance(self, critics: tuple, x, actions, raw):
        """``risk.choice_variance`` of every agent (A, *batch): Q_i at each one-hot own action e_j,
        weighted by agent i's choice probabilities softmax(logits_i)."""
        eye = jnp.eye(self.action_dim, dtype=self.dtype)
        q = jax.vmap(lambda e: self.own_action_values(critics, x, actions, jnp.broadcast_to(e, actions.shape)))(eye)
        probs = jnp.stack([jax.nn.softmax(out, axis=-1) for out in raw])  # (A, *batch, J)
        return risk.choice_variance(jnp.moveaxis(probs, -1, 0), q)

    def penalised_input(self, x, nu, so_far, t):
        """CVaR: every agent's penalised-critic input [x, s_i, t / T] with its augmented state
        s_i = ``risk.shortfall_state``, a list of one (*batch, critic_in + 2) per agent; else ``x``."""
        if not self.cfg.cvar:
            return x
        s = risk.shortfall_state(nu[:, None], so_far, t, self.cfg.gamma)  # (A, *batch)
        time = jnp.broadcast_to(t / self.T, x.shape[:-1]).astype(self.dtype)[..., None]
        return [jnp.concatenate([x, s_i[..., None], time], axis=-1) for s_i in s]

    def sampled_values(self, critics: Critics, actors, obs, t, key):
        """Q and the variance critic of every agent at K = ``variance_samples`` sampled joint
        actions of ``actors``, each (K, A, *batch)."""
        keys = prng.split(key, self.cfg.variance_samples)
        acts = jax.vmap(lambda k: self.policy(actors, obs, k, "sample")[0])(keys)  # (K, *batch, A, action_dim)
        x = jax.vmap(lambda a: self.critic_input(obs, a, t))(acts)
        q = jax.vmap(lambda x: self.critics_apply(critics.q, x))(x)
        m = jax.vmap(lambda x: self.critics_apply(critics.moment, x))(x)
        return q, m

    def state_variance(self, critics: Critics, actors, obs, t, key):
        """Lambda(x) of every agent at each state, averaged over K sampled joint actions (eq. 1), (A, *batch)."""
        q, m = self.sampled_values(critics, actors, obs, t, key)
        return self.moments_variance(m, q)

    def moments_variance(self, m, q):
        """Lambda(x) from the variance critic's and Q's values at K sampled joint actions on axis 0."""
        if self.cfg.variance_critic in ("direct", "to-go"):
            return risk.direct_state_variance(m, q)
        return risk.variance_of_return(m, q)

    def start_state_variance(self, critics: Critics, actors, key, n_states: int):
        """Lambda_hat(s0): the critics' variance estimate averaged over fresh start states, (A,)."""
        k_states, k_act = prng.split(key)
        states = jax.vmap(self.env.reset_state)(prng.split(k_states, n_states))
        obs = jax.vmap(self.env.observations)(states)
        return jnp.mean(self.state_variance(critics, actors, obs, states.t, k_act), axis=-1)

    def rollout(self, actors, state, key, n_steps: int, mode):
        """One rollout of ``n_steps`` steps without reset from ``state``: (episode discounted,
        episode undiscounted, whole-rollout discounted) returns, each (A,). ``mode`` as in
        ``heads_from_noise``."""
        env, T = self.env, self.T
        gamma = jnp.asarray(self.cfg.gamma, self.dtype)

        def step(carry, xs):
            state, ep_disc, ep_undisc, cont_disc = carry
            t, noise_t = xs
            actions = self.heads_from_noise(self.actor_outputs(actors, env.observations(state)), noise_t, mode)
            state = env.physics_step(state, actions)
            r = env.rewards(state)
            r_disc = gamma**t * r
            in_episode = t < T
            carry = (
                state,
                ep_disc + jnp.where(in_episode, r_disc, 0.0),
                ep_undisc + jnp.where(in_episode, r, 0.0),
                cont_disc + r_disc,
            )
            return carry, None

        zero = jnp.zeros((self.cfg.n_agents,), self.dtype)
        noise = self.action_noise(key, (n_steps,))
        (_, *returns), _ = jax.lax.scan(step, (state, zero, zero, zero), (jnp.arange(n_steps), noise))
        return tuple(returns)

    def rollout_start_state_variance(self, actors, key, n_states: int, n_rollouts: int, mode="sample"):
        """Monte Carlo Lambda_hat(s0), (A,): the ``vor`` of the policies (docs/algorithm.md,
        "Metrics") from ``rollout_returns``."""
        return risk.monte_carlo_vor(self.rollout_returns(actors, key, n_states, n_rollouts, mode))

    def rollout_returns(self, actors, key, n_states: int, n_rollouts: int, mode="sample", discounted: bool = True):
        """Discounted (or undiscounted) episode returns of the policies, (n_states, n_rollouts, A),
        from ``n_states`` fresh start states x ``n_rollouts`` rollouts; ``mode`` as in
        ``heads_from_noise``. The same key gives the same rollouts either way."""
        k_states, k_roll = prng.split(key)
        states = jax.vmap(self.env.reset_state)(prng.split(k_states, n_states))
        keys = prng.split(k_roll, n_states * n_rollouts).reshape((n_states, n_rollouts) + k_roll.shape)
        which = 0 if discounted else 1
        per_state = lambda st, ks: jax.vmap(lambda k: self.rollout(actors, st, k, self.T, mode)[which])(ks)  # noqa: E731
        return jax.vmap(per_state)(states, keys)

    # ------------------------------------------------------------------ acting
    def collect(self, run: RunState) -> tuple[RunState, dict]:
        """``train_every`` frames of the behaviour policy, stored in the replay buffer."""
        # the round's randomness in two draws, not two per frame: small random ops in a
        # sequential loop cost far more than their arithmetic on a CPU
        key, k_noise, k_fresh = prng.split(run.key, 3)
        n = self.cfg.train_every
        noise = self.action_noise(k_noise, (n,))
        fresh = jax.vmap(self.env.reset_state)(prng.split(k_fresh, n))

        def frame(carry, xs):
            state, ep_ret, so_far = carry
            noise_t, fresh_t = xs
            outputs = self.actor_outputs(run.actors, self.env.observations(state))
            actions = self.heads_from_noise(outputs, noise_t, "sample")
            _, new_state, rewards, done, _ = self.env.step_to(fresh_t, state, actions)
            ep_ret = ep_ret + rewards
            finished = jnp.where(done, ep_ret, 0.0)
            so_far_next = None if so_far is None else jnp.where(
                done, 0.0, risk.return_so_far(so_far, rewards, state.t, self.cfg.gamma))
            # the frame's output is the state after it, not before: a scan that outputs its
            # carry's old value copies the whole carry every frame
            return (new_state, jnp.where(done, 0.0, ep_ret), so_far_next), (new_state, actions, finished, done, so_far)

        (env_state, ep_ret, so_far), (after, actions, finished, done, so_far_before) = jax.lax.scan(
            frame, (run.env_state, run.episode_return, run.episode_so_far), (noise, fresh)
        )
        states = jax.tree_util.tree_map(lambda s0, s: jnp.concatenate([s0[None], s[:-1]]), run.env_state, after)
        run = dataclasses.replace(
            run, env_state=env_state, episode_return=ep_ret, episode_so_far=so_far,
            replay=replay_add(run.replay, states, actions, so_far_before), key=key,
        )
        return run, {"return_sum": finished.sum(0), "episodes": done.sum()}

    # ------------------------------------------------------------------ learning
    def update(self, run: RunState) -> tuple[RunState, dict]:
        """One update of every agent: critic targets, critic step, actor step, multiplier step,
        soft target update."""
        key, k_batch, k_targets, k_actor, k_s0 = prng.split(run.key, 5)
        batch = self.sample_batch(run, k_batch)
        targets = self.critic_targets(run, batch, k_targets)
        run, critic_losses = self.critic_step(run, batch, targets)
        run, actor_losses, q_mean = self.actor_step(run, batch, k_actor)
        run, risk_s0 = self.multiplier_step(run, k_s0)
        run = self.soft_target_update(run)
        run = dataclasses.replace(run, n_updates=run.n_updates + 1, key=key)
        losses = {f"{name}_loss": loss for name, loss in critic_losses.items()}
        return run, {**losses, "actor_loss": actor_losses, "q_mean": q_mean, "lambda": run.lam,
                     "risk_s0": risk_s0}

    def sample_batch(self, run: RunState, key) -> Batch:
        """A replay sample, its transition recomputed from the stored states and actions."""
        s, a, so_far = replay_sample(run.replay, key, self.cfg.batch_size)
        s_next = jax.vmap(self.env.physics_step)(s, a)
        obs = jax.vmap(self.env.observations)(s)
        mask = (jnp.ones_like(s_next.t) if self.cfg.bootstrap_at_time_limit else s_next.t < self.T).astype(self.dtype)
        return Batch(obs=obs, actions=a, t=s.t, x=self.critic_input(obs, a, s.t),
                     r=jax.vmap(self.env.rewards)(s_next).T, obs_next=jax.vmap(self.env.observations)(s_next),
                     t_next=s_next.t, mask=mask, so_far=None if so_far is None else so_far.T)

    def critic_targets(self, run: RunState, batch: Batch, key) -> dict[str, jax.Array]:
        """The TD target (A, B) of every critic, from the target networks."""
        c = self.cfg
        k_next, k_var = prng.split(key)
        a_next, _ = self.policy(run.actors_target, batch.obs_next, k_next, self.ddpg_mode)
        x_next = self.critic_input(batch.obs_next, a_next, batch.t_next)
        q_next = self.critics_apply(run.critics_target.q, x_next)
        targets = {"q": risk.q_target(batch.r, q_next, c.gamma, batch.mask)}
        if c.constrained and not c.cvar:
            m_next = self.critics_apply(run.critics_target.moment, x_next)
            if c.variance_critic == "direct":
                q_now = self.critics_apply(run.critics.q, batch.x)
                targets["moment"] = risk.direct_variance_target(batch.r, q_now, q_next, m_next, c.gamma, batch.mask)
            elif c.variance_critic == "to-go":
                q_k, var_k = self.sampled_values(run.critics_target, run.actors_target, batch.obs_next,
                                                 batch.t_next, prng.fold_in(k_var, 1))
                targets["moment"] = risk.variance_to_go_target(q_k, var_k, c.gamma, batch.mask)
            else:
                targets["moment"] = risk.second_moment_target(batch.r, q_next, m_next, c.gamma, batch.mask)
        if c.cvar:
            so_far_next = risk.return_so_far(batch.so_far, batch.r, batch.t, c.gamma)
            x_pen_next = self.penalised_input(x_next, run.nu, so_far_next, batch.t_next)
            q_pen_next = self.critics_apply(run.critics_target.penalised, x_pen_next)
            s_next = risk.shortfall_state(run.nu[:, None], so_far_next, batch.t_next, c.gamma)
            targets["penalised"] = risk.cvar_penalised_target(batch.r, q_pen_next, s_next, run.lam[:, None],
                                                              c.cvar_alpha, c.gamma, batch.t_next >= self.T)
        elif self.penalised:
            variance = self.state_variance(run.critics, run.actors, batch.obs, batch.t, k_var)
            r_pen = risk.penalised_reward(batch.r, run.lam[:, None], variance, self.delta[:, None])
            q_pen_next = self.critics_apply(run.critics_target.penalised, x_next)
            targets["penalised"] = risk.q_target(r_pen, q_pen_next, c.gamma, batch.mask)
        return jax.lax.stop_gradient(targets)

    def critic_step(self, run: RunState, batch: Batch, targets: dict) -> tuple[RunState, dict]:
        """One Adam step of every critic on its squared TD error; returns each kind's losses (A,)."""
        c = self.cfg

        inputs = {name: batch.x for name in self.critic_names}
        if self.penalised:
            inputs["penalised"] = self.penalised_input(batch.x, run.nu, batch.so_far, batch.t)

        def loss_fn(critics: Critics):
            per = {name: jnp.stack([jnp.mean((mlp_apply(critic, x)[..., 0] - y) ** 2) for critic, x, y
                                    in zip(getattr(critics, name), per_agent(inputs[name], c.n_agents), targets[name])])
                   for name in self.critic_names}
            return sum(v.sum() for v in per.values()), per

        (_, losses), g = jax.value_and_grad(loss_fn, has_aux=True)(run.critics)
        g = g.map(lambda net: clip_gradients(net, c.grad_clip, c.clip_mode))
        upd, critic_opt = self.critic_opt.update(g, run.critic_opt, run.critics)
        return dataclasses.replace(run, critics=optax.apply_updates(run.critics, upd), critic_opt=critic_opt), losses

    def actor_step(self, run: RunState, batch: Batch, key) -> tuple[RunState, jax.Array, jax.Array]:
        """One Adam step of every actor on its critic at its own policy's action (others' actions
        from the replay batch or their current policies), with the risk term in actor mode.
        Returns the run, the losses (A,) and the mean critic value (A,)."""
        c = self.cfg
        critics = run.critics
        if c.other_actions == "current":
            others = jax.lax.stop_gradient(self.policy(run.actors, batch.obs, prng.fold_in(key, 0), "sample")[0])
            x = self.critic_input(batch.obs, others, batch.t)
        else:
            others, x = batch.actions, batch.x
        x = self.penalised_input(x, run.nu, batch.so_far, batch.t)
        scored = [critics.penalised if self.penalised else critics.q] + ([critics.moment] if self.actor_uses_moment else [])
        own_keys = prng.split(prng.fold_in(key, 1), self.own_samples)

        def loss_fn(actors):
            raw = self.actor_outputs(actors, batch.obs)

            def values(k, mode):  # per scored critic kind: (A, B)
                own = self.heads(raw, k, mode)
                return [self.own_action_values(kind, x, others, own) for kind in scored]

            samples = jax.vmap(lambda k: values(k, "sample"))(own_keys)  # per kind: (K, A, B)
            # DDPG's term at its action: the first sample (gumbel), or the mean (gaussian)
            q = samples[0][0] if self.ddpg_mode == "sample" else values(own_keys[0], self.ddpg_mode)[0]
            if self.actor_term == "step":
                loss = risk.mean_variance_actor_loss(q, risk.action_variance(samples[0]), run.lam[:, None])
            elif self.actor_term == "choice":
                loss = risk.mean_variance_actor_loss(q, self.choice_variance(critics.q, x, others, raw), run.lam[:, None])
            elif self.actor_uses_moment:
                loss = risk.mean_variance_actor_loss(q, self.moments_variance(samples[1], samples[0]), run.lam[:, None])
            else:
                loss = -q
            reg = jnp.stack([jnp.mean(o**2) for o in raw])
            per = jnp.mean(loss, axis=-1) + c.logit_reg * reg
            return per.sum(), (per, q.mean(-1))

        (_, (losses, q_mean)), g = jax.value_and_grad(loss_fn, has_aux=True)(run.actors)
        g = tuple(clip_gradients(gi, c.grad_clip, c.clip_mode) for gi in g)
        upd, actor_opt = self.actor_opt.update(g, run.actor_opt, run.actors)
        return dataclasses.replace(run, actors=optax.apply_updates(run.actors, upd), actor_opt=actor_opt), losses, q_mean

    def multiplier_step(self, run: RunState, key) -> tuple[RunState, jax.Array]:
        """RC-MADDPG: the Lagrange multipliers' step on the constraint's violation (eq. 4), the
        slowest timescale: Lambda_hat(s0) - delta, or with the CVaR delta - CVaR_hat after nu's
        step. Returns the run and the estimate, Lambda_hat(s0) or CVaR_hat (A,) (zeros for MADDPG)."""
        c = self.cfg
        if not c.constrained:
            return run, jnp.zeros_like(run.lam)
        if c.cvar:  # one pool of returns: CVaR is over start states and noise alike
            returns = self.rollout_returns(run.actors, key, c.rollout_states, c.rollout_samples).reshape(-1, c.n_agents)
            # nu starts at the first pool's alpha-quantile: the estimate at a nu far from it is far
            # too low, and would wind the multiplier up before anything is learned
            nu = jnp.where(run.n_updates == 0, jnp.quantile(returns, c.cvar_alpha, axis=0), run.nu)
            run = dataclasses.replace(run, nu=risk.var_step(nu, returns, c.cvar_alpha, c.lr_nu))
            estimate = risk.cvar_rockafellar_uryasev(run.nu, returns, c.cvar_alpha)
        elif c.variance_estimate == "rollout":
            estimate = self.rollout_start_state_variance(run.actors, key, c.rollout_states, c.rollout_samples)
        else:
            estimate = self.start_state_variance(run.critics, run.actors, key, c.start_states)
        if c.multiplier == "fixed":
            return run, estimate
        # every update below acts on a measure bounded from above: the variance, or the negated CVaR
        measure, bound = (-estimate, -self.delta) if c.cvar else (estimate, self.delta)
        bound = risk.tightened_bound(bound, c.margin)
        pid, smoothed = run.pid, run.variance_ema
        if c.multiplier == "pid":
            lam, pid = risk.pid_lagrange_update(
                run.pid, measure, bound, c.pid_kp, c.pid_ki, c.pid_kd, c.pid_ema, c.lambda_max
            )
        else:
            # the multiplier decays under both "decay" and "multiplier"
            step = c.lr_lambda if c.schedule == "constant" else self._rate(c.lr_lambda, 1.0, True)(run.n_updates)
            smoothed = risk.seeded_ema(run.variance_ema, measure, c.variance_ema, run.n_updates == 0)
            if c.multiplier == "normalised":  # eq. 4's update on the relative violation
                rel = risk.relative_violation(smoothed, bound)
                lam = risk.lagrange_update(run.lam, rel, jnp.zeros_like(rel), step, c.lambda_max)
            else:
                lam = risk.lagrange_update(run.lam, smoothed, bound, step, c.lambda_max)
        # multiplier_delay: the multiplier (and the PID's state) waits while the estimate's EMA runs
        held = lambda old, new: jnp.where(run.n_updates < c.multiplier_delay, old, new)  # noqa: E731
        return dataclasses.replace(run, lam=held(run.lam, lam), pid=jax.tree_util.tree_map(held, run.pid, pid),
                                   variance_ema=smoothed), estimate

    def soft_target_update(self, run: RunState) -> RunState:
        """target <- (1 - tau) target + tau online, for every actor and critic."""
        tau = self.cfg.tau
        return dataclasses.replace(run, actors_target=optax.incremental_update(run.actors, run.actors_target, tau),
                                   critics_target=optax.incremental_update(run.critics, run.critics_target, tau))

    # ------------------------------------------------------------------ the program
    def train_chunk(self, runs: RunState, frame: jax.Array, n_rounds: int):
        """``n_rounds`` rounds for all seeds: collect, then update once warm (jit this)."""
        vupdate = jax.vmap(self.update)
        empty = jax.tree_util.tree_map(
            lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(vupdate, runs)[1]
        )

        def round_fn(carry, _):
            runs, frame = carry
            runs, stats = jax.vmap(self.collect)(runs)
            frame = frame + self.cfg.train_every
            warm = frame >= self.cfg.warmup  # shared by all seeds, so a real branch under vmap
            runs, metrics = jax.lax.cond(warm, vupdate, lambda r: (r, empty), runs)
            return (runs, frame), {**stats, **metrics, "updated": warm, "frame": frame}

        (runs, frame), out = jax.lax.scan(round_fn, (runs, frame), None, length=n_rounds)
        return runs, frame, out
