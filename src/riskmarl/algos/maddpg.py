"""MADDPG and RC-MADDPG in one trainer, readable top to bottom.

MADDPG (Lowe et al. 2017) as the openai/maddpg reference runs it; RC-MADDPG is the same
trainer plus a risk part (``constraint.Constrained``: a risk measure, a Lagrange multiplier
and where the constraint acts; docs/algorithm.md), MADDPG's being ``Unconstrained``.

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
from riskmarl.algos.constraint import Constrained, RiskState, Unconstrained
from riskmarl.algos.heads import HEADS
from riskmarl.algos.networks import mlp_above, mlp_apply, mlp_init
from riskmarl.algos.replay import Replay, replay_add, replay_init, replay_sample
from riskmarl.envs.base import Environment, float_dtype
from riskmarl.errors import ConfigError


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunState:
    """Everything one seed's run needs to continue (a pytree; vmapped over seeds)."""

    actors: tuple  # one policy per agent: {"layers": its MLP, "noise": its own noise scale ()}
    actors_target: tuple
    critics: dict  # critic name -> one MLP per agent: "q" (every algorithm) and the risk part's
    critics_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    env_state: object
    episode_return: jax.Array  # (A,) running return of the current episode
    replay: Replay
    n_updates: jax.Array  # () int32
    key: jax.Array
    risk: RiskState | None = None  # RC-MADDPG's multipliers and its measure's state; None for MADDPG
    tracked: jax.Array | None = None  # what the risk measure tracks along the episode (CVaR: the return so far)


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
    tracked: jax.Array | None  # (A, B) what the risk measure tracked before the transition


def clip_gradients(grads, max_norm: float):
    """Clip each weight and bias array of one network's gradients alone to norm ``max_norm``
    (openai's clip_by_norm)."""
    if max_norm <= 0:
        return grads
    clip = lambda g: optax.clip_by_global_norm(max_norm).update(g, optax.EmptyState())[0]  # noqa: E731
    return jax.tree_util.tree_map(clip, grads)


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
        self.head = HEADS[c.action_head](c, self.action_dim)
        self.risk = Constrained(c) if c.constrained else Unconstrained()
        A = c.n_agents
        self.actor_sizes = [(d, c.hidden, c.hidden, self.head.outputs) for d in self.env.obs_dims]
        self.critic_in = sum(self.env.obs_dims) + A * self.action_dim
        sizes = {"q": self.critic_in, **self.risk.critic_sizes(self.critic_in)}
        self.critic_names = tuple(sizes)
        self.critic_sizes = {name: (n_in, c.hidden, c.hidden, 1) for name, n_in in sizes.items()}
        decays = c.schedule == "decay"
        self.actor_opt = optax.adam(self._rate(c.actor_lr, 0.8, decays))
        self.critic_opt = optax.adam(self._rate(c.lr_critic, 0.6, decays))
        self.delta = jnp.asarray(c.deltas() if c.constrained else np.zeros(A), self.dtype)

    def _rate(self, base: float, power: float, decays: bool):
        """An optimiser's step size: base, or when it decays ``risk.decayed_step`` of the update count."""
        if not decays:
            return base
        return lambda n: risk.decayed_step(base, power, n, self.cfg.decay_updates)

    # ------------------------------------------------------------------ init
    def init(self, seed: jax.Array) -> RunState:
        c = self.cfg
        key = jax.random.PRNGKey(seed)
        key, k_act, k_crit, k_env = jax.random.split(key, 4)
        actors = tuple({"layers": mlp_init(k, s, self.dtype), "noise": jnp.ones((), self.dtype)}
                       for k, s in zip(jax.random.split(k_act, c.n_agents), self.actor_sizes))
        crit_keys = dict(zip(self.critic_names, jax.random.split(k_crit, len(self.critic_names))))
        critics = {name: tuple(mlp_init(k, self.critic_sizes[name], self.dtype)
                               for k in jax.random.split(crit_keys[name], c.n_agents))
                   for name in self.critic_names}
        env_state = self.env.reset_state(k_env)
        tracked = self.risk.tracked(c.n_agents, self.dtype)
        return RunState(
            actors=actors,
            actors_target=jax.tree_util.tree_map(jnp.copy, actors),  # own buffers: runs are donated
            critics=critics,
            critics_target=jax.tree_util.tree_map(jnp.copy, critics),
            actor_opt=self.actor_opt.init(actors),
            critic_opt=self.critic_opt.init(critics),
            env_state=env_state,
            episode_return=jnp.zeros((c.n_agents,), self.dtype),
            replay=replay_init(env_state, (c.n_agents, self.action_dim), c.buffer_size, self.dtype, tracked),
            n_updates=jnp.int32(0),
            key=key,
            risk=self.risk.init(c, self.dtype),
            tracked=tracked,
        )

    # ------------------------------------------------------------------ policies
    def policy(self, actors, obs, key, mode: Literal["sample", "argmax", "ddpg"]):
        """Joint action (..., A, action_dim) of all agents from their observations, and the
        actors' raw outputs: ``act`` of ``actor_outputs`` with fresh ``action_noise``."""
        raw = self.actor_outputs(actors, obs)
        return self.act(raw, self.action_noise(actors, key, raw[0].shape[:-1]), mode), raw

    @staticmethod
    def actor_outputs(actors, obs) -> list:
        """Every actor's raw output (logits, or the Gaussian head's pre-tanh mean and, learned, its
        pre-sigmoid std) on its observation."""
        return [mlp_apply(p["layers"], o) for p, o in zip(actors, obs)]

    def action_noise(self, actors, key, batch: tuple[int, ...]):
        """The behaviour noise of every agent for ``batch`` joint actions, (*batch, A, action_dim),
        in one draw: the head's (Gumbel or standard normal) times each actor's own noise scale.
        The scale is 1 but where the risk part steers it (``constraint="noise"``); no gradient
        reaches it."""
        scale = jnp.stack([jax.lax.stop_gradient(a["noise"]) for a in actors])
        return self.head.noise(key, batch + (self.cfg.n_agents, self.action_dim), self.dtype) * scale[:, None]

    def act(self, raw, noise, mode: Literal["sample", "argmax", "ddpg"]):
        """The joint action from the actors' outputs and pre-drawn ``action_noise``: ``sample`` =
        the stochastic policy (behaviour, rollouts, variance terms), ``argmax`` = the greedy one-hot
        or the mean, ``ddpg`` = the action DDPG's targets and actor gradient take (``heads``)."""
        def one(out, noise_i):
            if mode == "argmax":
                return self.head.greedy(out)
            return (self.head.sample if mode == "sample" else self.head.ddpg)(out, noise_i)

        return jnp.stack([one(out, noise[..., i, :]) for i, out in enumerate(raw)], axis=-2)

    # ------------------------------------------------------------------ critics
    def critic_input(self, obs, actions):
        """The centralised critics' input [all observations, a_1..a_n], batch axes leading."""
        return jnp.concatenate([*obs, actions.reshape(actions.shape[:-2] + (-1,))], axis=-1)

    @staticmethod
    def critics_apply(critics: tuple, x):
        """Every agent's critic of one kind on the same input, or on its own where ``x`` is a
        list of one input per agent (CVaR's augmented input): (A, *batch)."""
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

    def state_variance(self, critics: dict, actors, obs, t, key):
        """Lambda(x) of every agent at each state from the critics (eq. 1), over K =
        ``variance_samples`` joint actions sampled from ``actors``, (A, *batch)."""
        keys = prng.split(key, self.cfg.variance_samples)
        acts = jax.vmap(lambda k: self.policy(actors, obs, k, "sample")[0])(keys)  # (K, *batch, A, action_dim)
        x = jax.vmap(lambda a: self.critic_input(obs, a))(acts)
        q = jax.vmap(lambda x: self.critics_apply(critics["q"], x))(x)
        m = jax.vmap(lambda x: self.critics_apply(critics["moment"], x))(x)
        return self.risk.measure.moments_variance(m, q)

    def start_state_variance(self, critics: dict, actors, key, n_states: int):
        """Lambda_hat(s0): the critics' variance estimate averaged over fresh start states, (A,)."""
        k_states, k_act = prng.split(key)
        states = jax.vmap(self.env.reset_state)(prng.split(k_states, n_states))
        obs = jax.vmap(self.env.observations)(states)
        return jnp.mean(self.state_variance(critics, actors, obs, states.t, k_act), axis=-1)

    # ------------------------------------------------------------------ rollouts
    def rollout(self, actors, state, key, n_steps: int, mode="sample", scored: bool = False):
        """One rollout of ``n_steps`` steps without reset from ``state``: (episode discounted,
        episode undiscounted, whole-rollout discounted) returns, each (A,); ``mode`` as in ``act``.

        ``scored``: a fourth output, every agent's summed log-density of its own sampled actions
        (``heads``' ``log_prob``), and the trajectory held fixed, so that a gradient reaches the
        actors through those log-densities alone: the likelihood ratio's score (A,)."""
        env, T = self.env, self.T
        gamma = jnp.asarray(self.cfg.gamma, self.dtype)
        fixed = jax.lax.stop_gradient if scored else (lambda v: v)

        def step(carry, xs):
            state, ep_disc, ep_undisc, cont_disc, score = carry
            t, noise_t = xs
            raw = self.actor_outputs(actors, fixed(env.observations(state)))
            actions = self.act([fixed(out) for out in raw], noise_t, mode)
            if scored:
                score = score + jnp.stack([self.head.log_prob(out, noise_t[i]) for i, out in enumerate(raw)])
            state = env.physics_step(state, actions)
            r = env.rewards(state)
            r_disc = gamma**t * r
            in_episode = t < T
            carry = (
                state,
                ep_disc + jnp.where(in_episode, r_disc, 0.0),
                ep_undisc + jnp.where(in_episode, r, 0.0),
                cont_disc + r_disc,
                score,
            )
            return carry, None

        zero = jnp.zeros((self.cfg.n_agents,), self.dtype)
        noise = self.action_noise(actors, key, (n_steps,))
        (_, *returns, score), _ = jax.lax.scan(step, (state, zero, zero, zero, zero), (jnp.arange(n_steps), noise))
        return (*returns, score) if scored else tuple(returns)

    def rollout_returns(self, actors, key, n_states: int, n_rollouts: int, mode="sample", scored: bool = False):
        """``rollout``'s outputs for the policies, each (n_states, n_rollouts, A), from ``n_states``
        fresh start states x ``n_rollouts`` rollouts; ``mode`` and ``scored`` as in ``rollout``."""
        k_states, k_roll = prng.split(key)
        states = jax.vmap(self.env.reset_state)(prng.split(k_states, n_states))
        keys = prng.split(k_roll, n_states * n_rollouts).reshape((n_states, n_rollouts) + k_roll.shape)
        one = lambda st, k: self.rollout(actors, st, k, self.T, mode, scored)  # noqa: E731
        return jax.vmap(lambda st, ks: jax.vmap(lambda k: one(st, k))(ks))(states, keys)

    def rollout_start_state_variance(self, actors, key, n_states: int, n_rollouts: int, mode="sample"):
        """Monte Carlo Lambda_hat(s0), (A,): the ``vor`` of the policies (docs/algorithm.md,
        "Metrics") from ``rollout_returns``' discounted episode returns."""
        return risk.monte_carlo_vor(self.rollout_returns(actors, key, n_states, n_rollouts, mode)[0])

    # ------------------------------------------------------------------ acting
    def collect(self, run: RunState) -> tuple[RunState, dict]:
        """``train_every`` frames of the behaviour policy, stored in the replay buffer."""
        # the round's randomness in two draws, not two per frame: small random ops in a
        # sequential loop cost far more than their arithmetic on a CPU
        key, k_noise, k_fresh = prng.split(run.key, 3)
        n = self.cfg.train_every
        noise = self.action_noise(run.actors, k_noise, (n,))
        fresh = jax.vmap(self.env.reset_state)(prng.split(k_fresh, n))

        def frame(carry, xs):
            state, ep_ret, tracked = carry
            noise_t, fresh_t = xs
            actions = self.act(self.actor_outputs(run.actors, self.env.observations(state)), noise_t, "sample")
            _, new_state, rewards, done, _ = self.env.step_to(fresh_t, state, actions)
            ep_ret = ep_ret + rewards
            finished = jnp.where(done, ep_ret, 0.0)
            tracked_next, stored = self.risk.track(tracked, rewards, state.t, done)
            # the frame's output is the state after it, not before: a scan that outputs its
            # carry's old value copies the whole carry every frame
            return (new_state, jnp.where(done, 0.0, ep_ret), tracked_next), (new_state, actions, finished, done, stored)

        (env_state, ep_ret, tracked), (after, actions, finished, done, stored) = jax.lax.scan(
            frame, (run.env_state, run.episode_return, run.tracked), (noise, fresh)
        )
        states = jax.tree_util.tree_map(lambda s0, s: jnp.concatenate([s0[None], s[:-1]]), run.env_state, after)
        run = dataclasses.replace(
            run, env_state=env_state, episode_return=ep_ret, tracked=tracked,
            replay=replay_add(run.replay, states, actions, stored), key=key,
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
        run, risk_metrics = self.multiplier_step(run, k_s0)
        run = self.soft_target_update(run)
        run = dataclasses.replace(run, n_updates=run.n_updates + 1, key=key)
        losses = {f"{name}_loss": loss for name, loss in critic_losses.items()}
        return run, {**losses, "actor_loss": actor_losses, "q_mean": q_mean, **risk_metrics}

    def sample_batch(self, run: RunState, key) -> Batch:
        """A replay sample, its transition recomputed from the stored states and actions."""
        s, a, tracked = replay_sample(run.replay, key, self.cfg.batch_size)
        s_next = jax.vmap(self.env.physics_step)(s, a)
        obs = jax.vmap(self.env.observations)(s)
        mask = (jnp.ones_like(s_next.t) if self.cfg.bootstrap_at_time_limit else s_next.t < self.T).astype(self.dtype)
        return Batch(obs=obs, actions=a, t=s.t, x=self.critic_input(obs, a),
                     r=jax.vmap(self.env.rewards)(s_next).T, obs_next=jax.vmap(self.env.observations)(s_next),
                     t_next=s_next.t, mask=mask, tracked=None if tracked is None else tracked.T)

    def critic_targets(self, run: RunState, batch: Batch, key) -> dict[str, jax.Array]:
        """The TD target (A, B) of every critic, from the target networks: Q's, and the risk part's."""
        k_next, k_risk = prng.split(key)
        a_next, _ = self.policy(run.actors_target, batch.obs_next, k_next, "ddpg")
        x_next = self.critic_input(batch.obs_next, a_next)
        q_next = self.critics_apply(run.critics_target["q"], x_next)
        targets = {"q": risk.q_target(batch.r, q_next, self.cfg.gamma, batch.mask),
                   **self.risk.targets(self, run, batch, x_next, q_next, k_risk)}
        return jax.lax.stop_gradient(targets)

    def critic_step(self, run: RunState, batch: Batch, targets: dict) -> tuple[RunState, dict]:
        """One Adam step of every critic on its squared TD error; returns each kind's losses (A,)."""
        c = self.cfg
        inputs = {"q": batch.x, **self.risk.inputs(self, run.risk, batch.x, batch.tracked, batch.t)}

        def loss_fn(critics: dict):
            per = {name: jnp.stack([jnp.mean((mlp_apply(critic, x)[..., 0] - y) ** 2) for critic, x, y
                                    in zip(critics[name], per_agent(inputs[name], c.n_agents), targets[name])])
                   for name in self.critic_names}
            return sum(v.sum() for v in per.values()), per

        (_, losses), g = jax.value_and_grad(loss_fn, has_aux=True)(run.critics)
        g = {name: tuple(clip_gradients(net, c.grad_clip) for net in nets) for name, nets in g.items()}
        upd, critic_opt = self.critic_opt.update(g, run.critic_opt, run.critics)
        return dataclasses.replace(run, critics=optax.apply_updates(run.critics, upd), critic_opt=critic_opt), losses

    def actor_step(self, run: RunState, batch: Batch, key) -> tuple[RunState, jax.Array, jax.Array]:
        """One Adam step of every actor on its critic at its own policy's action (the others'
        from the replay batch), plus the risk part's actor term. Returns the run, the losses (A,)
        and the mean critic value (A,)."""
        c = self.cfg
        x = self.risk.inputs(self, run.risk, batch.x, batch.tracked, batch.t)["actor"]
        scored = run.critics[self.risk.actor_critic]
        own_keys = prng.split(prng.fold_in(key, 1), self.risk.own_samples)
        noise = jax.vmap(lambda k: self.action_noise(run.actors, k, batch.t.shape))(own_keys)  # (K, B, A, action_dim)

        def loss_fn(actors):
            raw = self.actor_outputs(actors, batch.obs)
            q = self.own_action_values(scored, x, batch.actions, self.act(raw, noise[0], "ddpg"))
            loss = self.risk.actor_loss(self, run, actors, run.critics, x, batch.actions, raw, noise, q,
                                        prng.fold_in(key, 2))
            reg = jnp.stack([jnp.mean(o**2) for o in raw])
            per = jnp.mean(loss, axis=-1) + c.logit_reg * reg
            return per.sum(), (per, q.mean(-1))

        (_, (losses, q_mean)), g = jax.value_and_grad(loss_fn, has_aux=True)(run.actors)
        g = tuple(clip_gradients(gi, c.grad_clip) for gi in g)
        upd, actor_opt = self.actor_opt.update(g, run.actor_opt, run.actors)
        return dataclasses.replace(run, actors=optax.apply_updates(run.actors, upd), actor_opt=actor_opt), losses, q_mean

    def multiplier_step(self, run: RunState, key) -> tuple[RunState, dict]:
        """RC-MADDPG: the risk measure's estimate at fresh start states and the Lagrange
        multipliers' step on its violation (eq. 4), the slowest timescale. Returns the run and
        the metrics ``lambda`` and ``risk_s0`` (the estimate; none for MADDPG)."""
        return self.risk.step(self, run, key)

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
