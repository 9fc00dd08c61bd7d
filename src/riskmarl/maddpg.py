"""MADDPG and RC-MADDPG in one trainer, readable top to bottom.

MADDPG (Lowe et al. 2017) as the openai/maddpg reference runs it (SPEC.md section 2),
and RC-MADDPG (the paper, SPEC.md section 3): MADDPG plus a second-moment critic per
agent, a variance-of-return estimate and a Lagrange multiplier on the slowest
timescale. ``algo="maddpg"`` is this trainer with the risk part switched off.

Everything a run does is a pure function of its state: ``Trainer.train_chunk`` runs
``n_rounds`` rounds (``train_every`` environment frames, then one update of every
agent) inside ``jit`` + ``lax.scan``, for all seeds at once with ``vmap``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax

from riskmarl import prng, risk
from riskmarl.keepaway import ACTION_DIM, EnvState, KeepAway, float_dtype
from riskmarl.networks import chain, matmul_flops, mlp_apply, mlp_init, mlp_matmuls, mlp_mse
from riskmarl.replay import Replay, replay_add, replay_init, replay_sample


class ConfigError(ValueError):
    """A configuration value is out of range; the message says which and why."""


@dataclasses.dataclass(frozen=True)
class Config:
    """One training run (all its seeds). Defaults are the openai/maddpg reference and the paper."""

    algo: Literal["maddpg", "rc-maddpg"] = "maddpg"
    """``maddpg`` (risk-neutral) or ``rc-maddpg`` (variance-of-return constrained, the paper)."""
    adversaries: int = 1
    """N, the number of adversaries (>= 1)."""
    good: int = 1
    """M, the number of good agents (>= 1)."""
    dynamics: Literal["classic", "mpe2"] = "classic"
    """Environment physics: ``classic`` (openai MPE, the paper's) or ``mpe2`` (Farama)."""
    action_head: Literal["gumbel", "gaussian"] = "gumbel"
    """``gumbel``: 5 logits, soft Gumbel-softmax samples (reference). ``gaussian``: tanh-bounded
    deterministic actor in [0,1]^5 plus Gaussian noise (continuous actions; use with mpe2)."""
    episodes: int = 60_000
    """Training episodes per seed (25 frames each); a multiple of train_every / 25."""
    seed: int = 0
    """Seed of the first run; the runs use seed, seed+1, ..."""
    seeds: int = 1
    """Independent runs trained together in one program (vmapped)."""
    gamma: float = 0.95
    """Discount factor."""
    lr_critic: float = 1e-2
    """Adam step size of the critics (the fastest timescale)."""
    lr_actor: float | None = None
    """Adam step size of the actors; default 1e-2 for maddpg (reference), 5e-3 for rc-maddpg (authors)."""
    tau: float = 0.01
    """Soft target update rate, applied after every update."""
    batch_size: int = 1024
    """Transitions per update (all agents use the same sampled indices)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (stored as compact physical states)."""
    warmup: int = 25_600
    """Frames collected before the first update (batch_size * 25 in the reference)."""
    train_every: int = 100
    """Frames between two updates of every agent."""
    hidden: int = 64
    """Width of the two hidden layers of every actor and critic."""
    grad_clip: float = 0.5
    """Gradient norm clip (0 disables)."""
    clip_mode: Literal["per-variable", "global"] = "per-variable"
    """``per-variable``: each weight/bias clipped alone (openai); ``global``: one norm per network."""
    logit_reg: float = 1e-3
    """Weight of mean(logits^2) in the actor loss (reference)."""
    other_actions: Literal["replay", "current"] = "replay"
    """Other agents' actions in the actor loss: from the replay batch (reference) or sampled
    from their current policies."""
    bootstrap_at_time_limit: bool = True
    """Bootstrap through the 25-step time limit as the reference does (critics then estimate an
    episode that continues). False masks the bootstrap at step 25 (finite-horizon return)."""
    critic_sees_time: bool = False
    """Append the normalised step t/25 to the centralised critics' input (actors never see it)."""
    exploration_std: float = 0.1
    """Std of the Gaussian exploration noise (gaussian head only)."""
    constraint: Literal["target", "actor"] = "target"
    """Where the variance constraint acts (rc-maddpg): ``target`` = Algorithm 1 line 9, penalty in
    the actor's critic target; ``actor`` = mean-variance term in the actor loss (a heuristic)."""
    variance_critic: Literal["second-moment", "direct"] = "second-moment"
    """``second-moment``: a critic of W = E[R^2 | x, a], variance W - Q^2 (the paper, Sobel's
    equation). ``direct``: a critic of Var[R | x, a] trained on the squared TD error
    (Sherstan et al. 2018; beyond the paper), which avoids the cancellation in W - Q^2."""
    actor_variance: Literal["action", "state", "step"] = "action"
    """``actor`` mode's variance term: ``action`` = W(x, a) - Q(x, a)^2 at the policy's one sampled
    action (SPEC.md section 3, literal); ``state`` = Lambda(x) of eq. 1 over ``variance_samples``
    reparameterised samples of the agent's own action; ``step`` = Var_k Q(x, a_k) over those
    samples alone, the variance one step of the agent's own noise adds (in Keep-Away, deterministic
    given the joint action, these terms sum to the return's variance; no variance critic enters).
    Averaged over the agent's own noise the ``action`` form is Lambda(x) - Var_a Q(x, a): it leaves
    out, and so rewards, the variance the agent's own randomness causes (``state`` and ``step``
    are beyond the paper)."""
    delta: tuple[float, ...] = ()
    """Variance bound delta_i: one value for every agent, or one per agent in world order."""
    lr_lambda: float = 1e-3
    """Step size b of the Lagrange multiplier (the slowest timescale)."""
    variance_ema: float = 1.0
    """EMA rate of Lambda_hat(s0) before the ``gradient`` or ``normalised`` multiplier sees it
    (seeded by the first estimate; 1 = none, the paper). A Monte Carlo estimate from a few
    start states is heavy-tailed, and the clipped ``normalised`` error would be biased by it."""
    lambda_init: float = 0.0
    """Initial multiplier."""
    lambda_max: float = 100.0
    """Upper end of the multiplier's projection interval [0, lambda_max]."""
    multiplier: Literal["gradient", "normalised", "pid"] = "gradient"
    """Multiplier update: ``gradient`` = projected gradient ascent on Lambda_hat - delta (paper);
    ``normalised`` = the same on (Lambda_hat - delta) / delta clipped to [-1, 1], so lambda moves
    at most lr_lambda per update whatever the variance's scale; ``pid`` = PID Lagrangian
    (Stooke et al. 2020)."""
    pid_kp: float = 1.0
    """PID: proportional gain."""
    pid_ki: float = 1e-3
    """PID: integral gain."""
    pid_kd: float = 1.0
    """PID: derivative gain."""
    pid_ema: float = 0.05
    """PID: EMA rate of the error and of the variance estimate."""
    pid_delay: int = 10
    """PID: updates between the two variance values whose difference is the derivative."""
    variance_estimate: Literal["critic", "rollout"] = "critic"
    """The multiplier's Lambda_hat(s0): ``critic`` = the critics' estimate at fresh start states
    (the paper); ``rollout`` = Monte Carlo, the variance of the discounted 25-step return over
    ``rollout_samples`` rollouts of the current policies from each of ``rollout_states`` fresh
    start states: the evaluated ``vor`` itself, unbiased (beyond the paper)."""
    start_states: int = 128
    """Fresh start states averaged in the critics' estimate Lambda_hat(s0)."""
    rollout_states: int = 16
    """Fresh start states of the ``rollout`` estimate of Lambda_hat(s0)."""
    rollout_samples: int = 8
    """Rollouts per start state in the ``rollout`` estimate of Lambda_hat(s0) (>= 2)."""
    variance_samples: int = 4
    """Sampled joint actions K per state in the variance estimate of a stochastic policy."""
    schedule: Literal["constant", "decay"] = "constant"
    """Step sizes: constant (default) or a_n = a_0 / (1 + n / decay_updates)^p with p = 0.6
    (critic), 0.8 (actor), 1.0 (multiplier), which satisfies the two-timescale conditions."""
    decay_updates: int = 1000
    """Updates after which a decaying step size has fallen by 2^p."""

    @property
    def actor_lr(self) -> float:
        if self.lr_actor is not None:
            return self.lr_actor
        return 1e-2 if self.algo == "maddpg" else 5e-3

    @property
    def n_agents(self) -> int:
        return self.adversaries + self.good

    @property
    def risk(self) -> bool:
        return self.algo == "rc-maddpg"

    @property
    def total_rounds(self) -> int:
        return self.episodes * 25 // self.train_every

    def deltas(self) -> np.ndarray:
        d = np.asarray(self.delta, np.float64)
        return np.broadcast_to(d, (self.n_agents,)) if d.size == 1 else d

    def validate(self) -> "Config":
        """Raise ConfigError naming the first bad value and what is allowed."""

        def need(ok, msg):
            if not ok:
                raise ConfigError(msg)

        for name in ("adversaries", "good", "episodes", "seeds", "batch_size", "buffer_size",
                     "train_every", "hidden", "start_states", "variance_samples", "pid_delay",
                     "decay_updates", "rollout_states", "rollout_samples"):
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"--{name.replace('_', '-')} must be an integer >= 1, got {v!r}")
        need(self.algo in ("maddpg", "rc-maddpg"), f"unknown algo {self.algo!r}; allowed: maddpg, rc-maddpg")
        need(self.dynamics in ("classic", "mpe2"), f"unknown dynamics {self.dynamics!r}; allowed: classic, mpe2")
        need(self.rollout_samples >= 2, f"--rollout-samples must be >= 2 (a variance needs two rollouts), got {self.rollout_samples}")
        need(self.actor_variance in ("action", "state", "step"),
             f"unknown actor_variance {self.actor_variance!r}; allowed: action, state, step")
        need(self.actor_variance == "action" or self.variance_samples >= 2,
             f"--actor-variance {self.actor_variance} needs --variance-samples >= 2, got {self.variance_samples}")
        need(self.warmup >= 0, f"--warmup must be >= 0, got {self.warmup}")
        need(self.warmup <= self.buffer_size, f"--warmup ({self.warmup}) cannot exceed --buffer-size ({self.buffer_size})")
        need(self.train_every % 25 == 0 or 25 % self.train_every == 0,
             f"--train-every must divide 25 or be a multiple of 25, got {self.train_every}")
        need((self.episodes * 25) % self.train_every == 0,
             f"--episodes x 25 must be a multiple of --train-every ({self.train_every}); got {self.episodes} episodes")
        need(0.0 <= self.gamma < 1.0, f"--gamma must be in [0, 1), got {self.gamma}")
        need(0.0 < self.tau <= 1.0, f"--tau must be in (0, 1], got {self.tau}")
        for name in ("lr_critic", "lr_lambda"):
            need(getattr(self, name) > 0, f"--{name.replace('_', '-')} must be > 0, got {getattr(self, name)}")
        need(self.actor_lr > 0, f"--lr-actor must be > 0, got {self.lr_actor}")
        need(self.grad_clip >= 0, f"--grad-clip must be >= 0 (0 disables), got {self.grad_clip}")
        need(self.exploration_std >= 0, f"--exploration-std must be >= 0, got {self.exploration_std}")
        need(self.lambda_max > 0, f"--lambda-max must be > 0, got {self.lambda_max}")
        need(0 <= self.lambda_init <= self.lambda_max,
             f"--lambda-init must be in [0, lambda-max={self.lambda_max}], got {self.lambda_init}")
        need(0 < self.pid_ema <= 1, f"--pid-ema must be in (0, 1], got {self.pid_ema}")
        need(0 < self.variance_ema <= 1, f"--variance-ema must be in (0, 1], got {self.variance_ema}")
        for name in ("pid_kp", "pid_ki", "pid_kd"):
            need(getattr(self, name) >= 0, f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if self.risk:
            d = np.asarray(self.delta, np.float64)
            need(d.size in (1, self.n_agents),
                 f"--delta needs 1 value or {self.n_agents} (one per agent, adversaries first), got {d.size}")
            need(bool(np.all(np.isfinite(d))) and bool(np.all(d >= 0)), f"--delta must be >= 0, got {list(self.delta)}")
        else:
            need(len(self.delta) == 0, "--delta is only used with --algo rc-maddpg")
        return self


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunState:
    """Everything one seed's run needs to continue (a pytree; vmapped over seeds)."""

    actors: tuple  # one MLP per agent
    actors_target: tuple
    critics: tuple  # critics[kind][agent], one MLP each
    critics_target: tuple
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    lam: jax.Array  # (A,) Lagrange multipliers
    pid: risk.PIDState
    variance_ema: jax.Array  # (A,) the smoothed Lambda_hat(s0) the gradient multiplier sees
    env_state: EnvState
    episode_return: jax.Array  # (A,) running return of the current episode
    replay: Replay
    n_updates: jax.Array  # () int32
    key: jax.Array


def _clip(grads, max_norm: float, mode: str):
    """Gradient clipping of one network's gradients: per variable (openai's clip_by_norm) or
    one norm for the network."""
    if max_norm <= 0:
        return grads

    def scale(norm2):
        return jnp.minimum(1.0, max_norm / jnp.maximum(jnp.sqrt(norm2), 1e-12))

    if mode == "per-variable":
        return jax.tree_util.tree_map(lambda g: g * scale(jnp.sum(g**2)), grads)
    s = scale(sum(jnp.sum(g**2) for g in jax.tree_util.tree_leaves(grads)))
    return jax.tree_util.tree_map(lambda g: g * s, grads)


class Trainer:
    """Pure functions of one configuration: ``init``, ``collect``, ``update``, ``train_chunk``."""

    def __init__(self, config: Config):
        self.cfg = config.validate()
        c = self.cfg
        self.env = KeepAway(c.adversaries, c.good, c.dynamics, "vector")
        self.dtype = float_dtype()
        self.T = self.env.max_steps
        # critic kinds stacked on one axis: Q (maddpg); Q, W (actor mode); Q_pen, Q, W (target mode)
        self.critic_kinds = 1 if not c.risk else (2 if c.constraint == "actor" else 3)
        self.q_moment = 1 if self.critic_kinds == 3 else 0
        self.w_moment = self.critic_kinds - 1
        # the actor loss's variance term (None: plain MADDPG or target mode), how many samples of
        # each agent's own action it takes, and whether it reads the W (moment) critic
        self.actor_term = c.actor_variance if (c.risk and c.constraint == "actor") else None
        self.own_samples = c.variance_samples if self.actor_term in ("state", "step") else 1
        self.actor_uses_w = self.actor_term in ("action", "state")
        A = c.n_agents
        self.actor_sizes = [(d, c.hidden, c.hidden, ACTION_DIM) for d in self.env.obs_dims]
        self.critic_in = sum(self.env.obs_dims) + A * ACTION_DIM + int(c.critic_sees_time)
        self.critic_sizes = (self.critic_in, c.hidden, c.hidden, 1)
        self.actor_opt = optax.adam(self._rate(c.actor_lr, 0.8))
        self.critic_opt = optax.adam(self._rate(c.lr_critic, 0.6))
        self.delta = jnp.asarray(c.deltas() if c.risk else np.zeros(A), self.dtype)

    def _rate(self, base: float, power: float):
        if self.cfg.schedule == "constant":
            return base
        return lambda n: base / (1.0 + n / self.cfg.decay_updates) ** power

    # ------------------------------------------------------------------ init
    def init(self, seed: jax.Array) -> RunState:
        c = self.cfg
        key = jax.random.PRNGKey(seed)
        key, k_act, k_crit, k_env = jax.random.split(key, 4)
        actors = tuple(mlp_init(k, s, self.dtype) for k, s in zip(jax.random.split(k_act, c.n_agents), self.actor_sizes))
        crit_keys = jax.random.split(k_crit, self.critic_kinds * c.n_agents).reshape(self.critic_kinds, c.n_agents, -1)
        critics = tuple(tuple(mlp_init(k, self.critic_sizes, self.dtype) for k in keys) for keys in crit_keys)
        env_state = self.env.reset_state(k_env)
        return RunState(
            actors=actors,
            actors_target=jax.tree_util.tree_map(jnp.copy, actors),  # own buffers: runs are donated
            critics=critics,
            critics_target=jax.tree_util.tree_map(jnp.copy, critics),
            actor_opt=self.actor_opt.init(actors),
            critic_opt=self.critic_opt.init(critics),
            lam=jnp.full((c.n_agents,), c.lambda_init, self.dtype),
            pid=risk.pid_init(c.n_agents, c.pid_delay, self.dtype, c.lambda_init),
            variance_ema=jnp.zeros((c.n_agents,), self.dtype),
            env_state=env_state,
            episode_return=jnp.zeros((c.n_agents,), self.dtype),
            replay=replay_init(env_state, (c.n_agents, ACTION_DIM), c.buffer_size, self.dtype),
            n_updates=jnp.int32(0),
            key=key,
        )

    # ------------------------------------------------------------------ policies
    def policy(self, actors, obs, key, mode: Literal["explore", "sample", "argmax"]):
        """Joint action (..., A, 5) of all agents from their observations.

        ``explore``: behaviour action (Gumbel-softmax sample, or mean + Gaussian noise);
        ``sample``: the same without the Gaussian head's noise; ``argmax``: greedy
        one-hot (gumbel) or the mean (gaussian). Returns (actions, raw outputs).
        """
        raw = self.actor_outputs(actors, obs)
        return self.heads(raw, key, mode), raw

    @staticmethod
    def actor_outputs(actors, obs) -> list:
        """Every actor's raw output (logits, or the Gaussian head's pre-tanh mean) on its observation."""
        return [mlp_apply(p, o) for p, o in zip(actors, obs)]

    def heads(self, raw, key, mode):
        """The joint action (..., A, 5) from the actors' outputs (see ``policy``)."""
        return self.heads_from_noise(raw, self.action_noise(key, raw[0].shape[:-1]), mode)

    def action_noise(self, key, batch: tuple[int, ...]):
        """The behaviour noise of every agent for ``batch`` joint actions, (*batch, A, 5), in one
        draw: Gumbel (gumbel head) or standard normal (gaussian head)."""
        shape = batch + (self.cfg.n_agents, ACTION_DIM)
        if self.cfg.action_head == "gumbel":
            return prng.gumbel(key, shape, self.dtype)
        return prng.normal(key, shape, self.dtype)

    def heads_from_noise(self, raw, noise, mode):
        """The joint action (..., A, 5) from the actors' outputs and pre-drawn ``action_noise``;
        ``mode`` is one mode for every agent or a tuple of one per agent."""
        modes = (mode,) * len(raw) if isinstance(mode, str) else mode
        return jnp.stack([self._head(out, noise[..., i, :], m) for i, (out, m) in enumerate(zip(raw, modes))], axis=-2)

    def _head(self, out, noise, mode):
        if self.cfg.action_head == "gumbel":
            if mode == "argmax":
                return jax.nn.one_hot(jnp.argmax(out, axis=-1), ACTION_DIM, dtype=out.dtype)
            return jax.nn.softmax(out + noise, axis=-1)
        mean = 0.5 * (jnp.tanh(out) + 1.0)
        if mode == "explore":
            return jnp.clip(mean + self.cfg.exploration_std * noise, 0.0, 1.0)
        return mean

    def _target_mode(self):
        # target actions: Gumbel samples of the target actors (reference); DDPG's mean otherwise
        return "sample" if self.cfg.action_head == "gumbel" else "argmax"

    # ------------------------------------------------------------------ critics
    def critic_input(self, obs, actions, t, own: tuple[int, jax.Array] | None = None):
        """[x = all observations, a_1..a_n (, t/25)] with batch axes leading, as the parts of the
        critics' input (``networks.chain``), which the native kernels read where they lie: XLA
        does not concatenate them. ``own = (i, a)``: agent i's action replaced by ``a``."""
        joint = actions.reshape(actions.shape[:-2] + (-1,))
        if own is None:
            acts = [joint]
        else:
            i, a = own
            acts = [p for p in ((joint, 0, ACTION_DIM * i), a, (joint, ACTION_DIM * (i + 1), joint.shape[-1]))
                    if not isinstance(p, tuple) or p[1] < p[2]]
        parts = [*obs, *acts]
        if self.cfg.critic_sees_time:
            time = jnp.broadcast_to(t / self.T, obs[0].shape[:-1]).astype(self.dtype)
            parts.append(time[..., None])
        return tuple(parts)

    @staticmethod
    def critics_apply(critics, inp):
        """Every critic (``critics[kind][agent]``) on the same input: (kinds, A, *batch).

        The critics are separate MLPs, not one whose leaves stack them: a critic's parameters
        sliced out of a stack are a copy of each (and its gradient another, padded back into
        the stack's shape) every update, and vmapped over a stack each hidden layer comes out
        agent-minor and is transposed (README, Performance)."""
        return jnp.stack([jnp.stack([mlp_apply(critic, inp)[..., 0] for critic in kind]) for kind in critics])

    def state_variance(self, critics, actors, obs, t, key):
        """Lambda(x) of every agent at each state, averaged over K sampled joint actions (SPEC 3)."""
        K = self.cfg.variance_samples
        keys = prng.split(key, K)
        acts = jax.vmap(lambda k: self.policy(actors, obs, k, "sample")[0])(keys)  # (K, *batch, A, 5)
        # the K inputs concatenated: in parts, each sample's copy of the observations is a fusion
        # of its own that forms them again (with the start states' draw: 1.7 ms against 0.09, 1v1, 8 seeds)
        inp = jax.vmap(lambda a: jnp.concatenate(self.critic_input(obs, a, t), axis=-1))(acts)
        pair = critics[self.q_moment :]  # the (Q, W) moment critics
        moments = jax.vmap(lambda x: self.critics_apply(pair, x))(inp)  # (K, 2, A, *batch)
        return self.moments_variance(moments[:, 1], moments[:, 0])

    def moments_variance(self, w, q):
        """Lambda(x) from the moment critics at K sampled joint actions on axis 0."""
        if self.cfg.variance_critic == "direct":
            return risk.direct_state_variance(w, q)
        return risk.variance_of_return(w, q)

    def start_state_variance(self, critics, actors, key, n_states: int):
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
        """Monte Carlo Lambda_hat(s0), (A,): the ``vor`` of the policies (SPEC 4) from ``n_states``
        fresh start states x ``n_rollouts`` rollouts (``mode`` as in ``heads_from_noise``)."""
        S, K = n_states, n_rollouts
        k_states, k_roll = prng.split(key)
        states = jax.vmap(self.env.reset_state)(prng.split(k_states, S))
        keys = prng.split(k_roll, S * K).reshape((S, K) + k_roll.shape)
        per_state = lambda st, ks: jax.vmap(lambda k: self.rollout(actors, st, k, self.T, mode)[0])(ks)  # noqa: E731
        return risk.monte_carlo_vor(jax.vmap(per_state)(states, keys))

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
            state, ep_ret = carry
            noise_t, fresh_t = xs
            outputs = self.actor_outputs(run.actors, self.env.observations(state))
            actions = self.heads_from_noise(outputs, noise_t, "explore")
            _, new_state, rewards, done, _ = self.env.step_to(fresh_t, state, actions)
            ep_ret = ep_ret + rewards
            finished = jnp.where(done, ep_ret, 0.0)
            # the frame's output is the state after it, not before: a scan that outputs its
            # carry's old value copies the whole carry every frame
            return (new_state, jnp.where(done, 0.0, ep_ret)), (new_state, actions, finished, done)

        (env_state, ep_ret), (after, actions, finished, done) = jax.lax.scan(
            frame, (run.env_state, run.episode_return), (noise, fresh)
        )
        states = jax.tree_util.tree_map(lambda s0, s: jnp.concatenate([s0[None], s[:-1]]), run.env_state, after)
        run = dataclasses.replace(
            run, env_state=env_state, episode_return=ep_ret, replay=replay_add(run.replay, states, actions), key=key
        )
        return run, {"return_sum": finished.sum(0), "episodes": done.sum()}

    # ------------------------------------------------------------------ learning
    def update(self, run: RunState) -> tuple[RunState, dict]:
        """One critic step, one actor step and one multiplier step for every agent."""
        c = self.cfg
        key, k_batch, k_next, k_var, k_actor, k_s0 = prng.split(run.key, 6)
        s, a = replay_sample(run.replay, k_batch, c.batch_size)
        obs = jax.vmap(self.env.observations)(s)
        s_next = jax.vmap(self.env.physics_step)(s, a)
        r = jax.vmap(self.env.rewards)(s_next).T  # (A, B)
        obs_next = jax.vmap(self.env.observations)(s_next)
        mask = jnp.ones_like(r[0]) if c.bootstrap_at_time_limit else (s_next.t < self.T).astype(self.dtype)

        a_next, _ = self.policy(run.actors_target, obs_next, k_next, self._target_mode())
        nxt = self.critics_apply(run.critics_target, self.critic_input(obs_next, a_next, s_next.t))
        q_next, w_next = nxt[self.q_moment], nxt[self.w_moment]
        targets = [risk.q_target(r, q_next, c.gamma, mask)]
        if self.critic_kinds == 3:  # target mode: the actor's critic learns the penalised reward
            variance = self.state_variance(run.critics, run.actors, obs, s.t, k_var)
            r_pen = risk.penalised_reward(r, run.lam[:, None], variance, self.delta[:, None])
            targets.insert(0, risk.q_target(r_pen, nxt[0], c.gamma, mask))
        inp = self.critic_input(obs, a, s.t)
        if self.critic_kinds >= 2 and c.variance_critic == "direct":
            moment_q = run.critics[self.q_moment : self.q_moment + 1]
            q_now = self.critics_apply(moment_q, inp)[0]
            targets.append(risk.direct_variance_target(r, q_now, q_next, w_next, c.gamma, mask))
        elif self.critic_kinds >= 2:
            targets.append(risk.second_moment_target(r, q_next, w_next, c.gamma, mask))
        y = jax.lax.stop_gradient(jnp.stack(targets))  # (kinds, A, B)

        def critic_loss(critics):
            per = jnp.stack([jnp.stack([mlp_mse(critic, inp, y[k, i]) for i, critic in enumerate(kind)])
                             for k, kind in enumerate(critics)])  # (kinds, A)
            return per.sum(), per

        (_, critic_losses), g = jax.value_and_grad(critic_loss, has_aux=True)(run.critics)
        g = tuple(tuple(_clip(gi, c.grad_clip, c.clip_mode) for gi in kind) for kind in g)
        upd, critic_opt = self.critic_opt.update(g, run.critic_opt, run.critics)
        critics = optax.apply_updates(run.critics, upd)

        if c.other_actions == "current":
            others, _ = self.policy(run.actors, obs, k_actor, "sample")
            others = jax.lax.stop_gradient(others)
        else:
            others = a
        k_own = prng.fold_in(k_actor, 1)
        own_keys = jnp.concatenate([k_own[None], prng.split(prng.fold_in(k_actor, 2), self.own_samples - 1)])

        # Critic i sees the batch's joint action with agent i's own replaced by its policy's; the
        # critics of every kind the loss uses share each sample's own actions.
        kinds = (0, self.w_moment) if self.actor_uses_w else (0,)
        if self.own_samples == 1:
            # one sample: each critic as it is, on that input in parts (the own action one of them)
            def critics_of_sample(raw, key):  # per kind, (A, B)
                own = self.heads(raw, key, "sample")  # (B, A, 5)
                return [jnp.stack([mlp_apply(critic, self.critic_input(obs, others, s.t, (i, own[..., i, :])))[..., 0]
                                   for i, critic in enumerate(critics[kind])]) for kind in kinds]
        else:
            # several: the first layer is linear, so its pre-activation is the batch input's plus
            # the own-action change times agent i's five rows of the weight. The batch input's
            # product is formed once, and critic i on a sample is the chain of those rows (with
            # that product added) and its layers above.
            x_batch = self.critic_input(obs, others, s.t)
            own_rows = [sum(self.env.obs_dims) + ACTION_DIM * i for i in range(c.n_agents)]

            def own_action_critic(critic, r):
                base = chain(critic[:1], x_batch)
                own = {"w": critic[0]["w"][r : r + ACTION_DIM], "b": jnp.zeros_like(critic[0]["b"])}
                return [own, *critic[1:]], base

            own_critics = [[own_action_critic(critic, r) for critic, r in zip(critics[kind], own_rows)] for kind in kinds]

            def critics_of_sample(raw, key):  # per kind, (A, B)
                change = self.heads(raw, key, "sample") - others  # (B, A, 5)
                return [jnp.stack([chain(layers, change[..., i, :], add=base)[..., 0]
                                   for i, (layers, base) in enumerate(parts)]) for parts in own_critics]

        def actor_loss(actors):
            raw = self.actor_outputs(actors, obs)
            if self.own_samples == 1:  # a vmap of one would hand the kernels copies of the batch's parts
                samples = [x[None] for x in critics_of_sample(raw, own_keys[0])]
            else:
                samples = jax.vmap(lambda k: critics_of_sample(raw, k))(own_keys)
            q = samples[0]  # (K, A, B); samples[1] the W critics' if the loss uses them
            if self.actor_term == "step":
                loss = risk.mean_variance_actor_loss(q[0], risk.action_variance(q), run.lam[:, None])
            elif self.actor_uses_w:
                loss = risk.mean_variance_actor_loss(q[0], self.moments_variance(samples[1], q), run.lam[:, None])
            else:
                loss = -q[0]
            reg = jnp.stack([jnp.mean(o**2) for o in raw])
            per = jnp.mean(loss, axis=-1) + c.logit_reg * reg
            return per.sum(), (per, q[0].mean(-1))

        (_, (actor_losses, q_mean)), g = jax.value_and_grad(actor_loss, has_aux=True)(run.actors)
        g = tuple(_clip(gi, c.grad_clip, c.clip_mode) for gi in g)
        upd, actor_opt = self.actor_opt.update(g, run.actor_opt, run.actors)
        actors = optax.apply_updates(run.actors, upd)

        lam, pid, smoothed = run.lam, run.pid, run.variance_ema
        variance_s0 = jnp.zeros_like(lam)
        if c.risk:
            if c.variance_estimate == "rollout":
                variance_s0 = self.rollout_start_state_variance(actors, k_s0, c.rollout_states, c.rollout_samples)
            else:
                variance_s0 = self.start_state_variance(critics, actors, k_s0, c.start_states)
            if c.multiplier == "pid":
                lam, pid = risk.pid_lagrange_update(
                    pid, variance_s0, self.delta, c.pid_kp, c.pid_ki, c.pid_kd, c.pid_ema, c.lambda_max
                )
            else:
                step = c.lr_lambda if c.schedule == "constant" else self._rate(c.lr_lambda, 1.0)(run.n_updates)
                smoothed = risk.seeded_ema(smoothed, variance_s0, c.variance_ema, run.n_updates == 0)
                if c.multiplier == "normalised":  # eq. 4's update on the relative violation
                    rel = risk.relative_violation(smoothed, self.delta)
                    lam = risk.lagrange_update(lam, rel, jnp.zeros_like(rel), step, c.lambda_max)
                else:
                    lam = risk.lagrange_update(lam, smoothed, self.delta, step, c.lambda_max)

        soft = lambda tgt, src: jax.tree_util.tree_map(lambda t_, s_: (1 - c.tau) * t_ + c.tau * s_, tgt, src)  # noqa: E731
        run = dataclasses.replace(
            run,
            actors=actors,
            actors_target=soft(run.actors_target, actors),
            critics=critics,
            critics_target=soft(run.critics_target, critics),
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            lam=lam,
            pid=pid,
            variance_ema=smoothed,
            n_updates=run.n_updates + 1,
            key=key,
        )
        metrics = {
            "critic_loss": critic_losses,
            "actor_loss": actor_losses,
            "q_mean": q_mean,
            "lambda": lam,
            "variance_s0": variance_s0,
        }
        return run, metrics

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

    # ------------------------------------------------------------------ cost model
    def update_matmuls(self) -> list:
        """Every matrix product of one update round of every agent, as (kind, rows, k, n) (see
        ``networks.mlp_matmuls``): forward passes, weight gradients where parameters are
        trained and input gradients where something upstream is differentiated."""
        c = self.cfg
        B, K, A, C = c.batch_size, c.variance_samples, c.n_agents, self.critic_kinds

        def actors(batch, **kw):
            return [m for s in self.actor_sizes for m in mlp_matmuls(s, batch, **kw)]

        def critics(n, batch, **kw):
            return n * mlp_matmuls(self.critic_sizes, batch, **kw)

        total = actors(B) + critics(C * A, B)  # target actions and target critics
        total += critics(C * A, B, weight_grad=True)  # critic regression
        total += actors(B, weight_grad=True)  # actor forward + backward
        samples, used = self.own_samples, 2 if self.actor_uses_w else 1
        # critics in the actor loss, differentiated down to the own action: with one sample, each
        # whole; with several, the batch input's first-layer product once, then per sample the own
        # action's five rows and the layers above
        H = self.critic_sizes[1]
        total += used * A * [("forward", B, self.critic_in, H)]
        own = [("input_grad", B, ACTION_DIM, H)] + ([("forward", B, ACTION_DIM, H)] if samples > 1 else [])
        total += used * samples * A * (own + mlp_matmuls(self.critic_sizes[1:], B, input_grad=True))
        if c.other_actions == "current":
            total += actors(B)
        if c.risk:
            if c.variance_critic == "direct":
                total += critics(A, B)  # Q(x, a) in the TD error
            # Lambda(x) from K sampled joint actions: the actors run once (the samples share their
            # outputs), the moment critics once per sample
            if C == 3:
                total += actors(B) + critics(2 * A * K, B)  # in the penalised target
            if c.variance_estimate == "rollout":  # Lambda_hat(s0): one actor pass per rollout step
                total += self.T * actors(c.rollout_states * c.rollout_samples)
            else:
                total += actors(c.start_states) + critics(2 * A * K, c.start_states)
        return total

    def update_flops(self) -> int:
        """Matmul FLOPs of one update round of every agent (2 per multiply-add), exactly."""
        return matmul_flops(self.update_matmuls())
