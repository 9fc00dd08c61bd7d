"""The training configuration: one dataclass, a docstring per field, validated before use.

Defaults are the openai/maddpg reference (docs/algorithm.md, "MADDPG") and the paper's
RC-MADDPG (docs/algorithm.md, "RC-MADDPG"); every field is a flag of ``riskmarl train``.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Literal

import numpy as np

from riskmarl.errors import ConfigError

Task = Literal["keepaway", "physical-deception", "predator-prey"]
"""The environments (``riskmarl.envs.TASKS``)."""


@dataclasses.dataclass(frozen=True)
class Config:
    """One training run (all its seeds). Defaults are the openai/maddpg reference and the paper."""

    algo: Literal["maddpg", "rc-maddpg"] = "maddpg"
    """``maddpg`` (risk-neutral) or ``rc-maddpg`` (risk-constrained: the paper)."""
    risk: Literal["variance", "cvar"] = "variance"
    """rc-maddpg's constrained risk measure: ``variance`` = the variance of return (the paper),
    vor_i <= delta_i; ``cvar`` = CVaR_alpha of the discounted 25-step return, the mean of its
    worst ``cvar_alpha``-fraction, CVaR_i >= delta_i (the supplement; Chow et al. 2018): a bound
    from below in the return's units, so usually negative (docs/algorithm.md, "CVaR")."""
    cvar_alpha: float = 0.1
    """CVaR's tail fraction alpha in (0, 1]: the worst alpha-fraction of the returns."""
    lr_nu: float = 0.01
    """Step of each agent's learned VaR variable nu (``--risk cvar``; the supplement's 0.01)."""
    task: Task = "keepaway"
    """The environment (``riskmarl.envs.TASKS``): ``keepaway`` (MPE's simple_push),
    ``physical-deception`` (simple_adversary) or ``predator-prey`` (simple_tag)."""
    adversaries: int = 1
    """N, the number of adversaries (>= 1; physical-deception has exactly 1)."""
    good: int = 1
    """M, the number of good agents (>= 1; in physical-deception also the number of landmarks)."""
    obstacles: int | None = None
    """L, predator-prey's obstacles (>= 0; default mpe2's 2); only with --task predator-prey."""
    dynamics: Literal["classic", "mpe2"] = "classic"
    """Environment physics: ``classic`` (openai MPE, the paper's) or ``mpe2`` (Farama)."""
    action_head: Literal["gumbel", "gaussian"] = "gumbel"
    """``gumbel``: 5 logits, soft Gumbel-softmax samples (reference). ``gaussian``: tanh-bounded
    deterministic actor in [0,1]^5 plus Gaussian noise (continuous actions; use with mpe2)."""
    episodes: int = 60_000
    """Training episodes per seed; episodes x the episode length must be a multiple of train_every."""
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
    """Std of the Gaussian exploration noise (gaussian head only); with ``gaussian_std="learned"``
    the std where each actor's learned std starts (its range is (0, 2 exploration_std))."""
    gaussian_std: Literal["fixed", "learned"] = "fixed"
    """The gaussian head's noise: ``fixed`` at exploration_std (DDPG), or ``learned``: each actor
    also outputs its std per action dimension, so that a variance term can lower its own noise
    as the gumbel head does by sharpening its logits (docs/algorithm.md, "Continuous actions")."""
    constraint: Literal["target", "actor"] = "target"
    """Where the variance constraint acts (rc-maddpg): ``target`` = Algorithm 1 line 9, penalty in
    the actor's critic target; ``actor`` = mean-variance term in the actor loss (a heuristic)."""
    variance_critic: Literal["second-moment", "direct", "to-go"] = "second-moment"
    """``second-moment``: a critic of W = E[R^2 | x, a], variance W - Q^2 (the paper, Sobel's
    equation). ``direct``: a critic of Var[R | x, a] trained on the squared TD error
    (Sherstan et al. 2018; beyond the paper), which avoids the cancellation in W - Q^2.
    ``to-go``: a critic of the same Var[R | x, a] trained on the per-step cost, the variance of
    Q over ``variance_samples`` sampled next joint actions, with discount gamma^2 (beyond the
    paper; needs an environment deterministic given the joint action, as Keep-Away is). With
    ``actor_variance="state"`` the actor then sees how its action changes the variance of the
    future, not only its own next action's."""
    actor_variance: Literal["action", "state", "step", "choice"] = "action"
    """``actor`` mode's variance term: ``action`` = W(x, a) - Q(x, a)^2 at the policy's one sampled
    action (docs/algorithm.md, "RC-MADDPG", literal); ``state`` = Lambda(x) of eq. 1 over ``variance_samples``
    reparameterised samples of the agent's own action; ``step`` = Var_k Q(x, a_k) over those
    samples alone, the variance one step of the agent's own noise adds (in Keep-Away, deterministic
    given the joint action, these terms sum to the return's variance; no variance critic enters).
    Averaged over the agent's own noise the ``action`` form is Lambda(x) - Var_a Q(x, a): it leaves
    out, and so rewards, the variance the agent's own randomness causes (``state`` and ``step``
    are beyond the paper). ``choice`` (gumbel head): the step term over the agent's discrete
    choice, exactly: the one-hot actions weighted by softmax(logits) (``risk.choice_variance``),
    where soft samples average a policy's choices and so reward spreading them."""
    delta: tuple[float, ...] = ()
    """The bound delta_i: one value for every agent, or one per agent in world order. The
    variance's upper bound (>= 0), or with ``--risk cvar`` CVaR's lower bound (any sign)."""
    lr_lambda: float = 1e-3
    """Step size b of the Lagrange multiplier (the slowest timescale)."""
    variance_ema: float = 1.0
    """EMA rate of Lambda_hat(s0) before the ``gradient`` or ``normalised`` multiplier sees it
    (seeded by the first estimate; 1 = none, the paper). A Monte Carlo estimate from a few
    start states is heavy-tailed, and the clipped ``normalised`` error would be biased by it."""
    lambda_init: tuple[float, ...] = (0.0,)
    """Initial multiplier (with ``fixed``, the held one): one value for every agent, or one per
    agent in world order (adversaries first), as for ``delta``."""
    margin: float = 0.0
    """The multiplier's safety margin m in [0, 1): it steers its estimate to (1 - m) delta for
    the variance's bound, or delta + m |delta| for CVaR's bound from below, instead of delta.
    Its fixed point holds a seed's training estimate at that target, and the final policies of
    different seeds scatter around it, so at m = 0 about half of them end above delta
    (docs/algorithm.md, "5. A margin under the bound"). 0: the paper."""
    lambda_max: float = 100.0
    """Upper end of the multiplier's projection interval [0, lambda_max]."""
    multiplier: Literal["gradient", "normalised", "pid", "fixed"] = "gradient"
    """Multiplier update: ``gradient`` = projected gradient ascent on Lambda_hat - delta (paper);
    ``normalised`` = the same on (Lambda_hat - delta) / delta clipped to [-1, 1], so lambda moves
    at most lr_lambda per update whatever the variance's scale; ``pid`` = PID Lagrangian
    (Stooke et al. 2020); ``fixed`` = lambda held at lambda_init (a point of the reward-risk
    frontier; at 0, the control that trains like RC-MADDPG without the constraint)."""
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
    schedule: Literal["constant", "decay", "multiplier"] = "constant"
    """Step sizes: constant (default); ``decay``: a_n = a_0 / (1 + n / decay_updates)^p with
    p = 0.6 (critic), 0.8 (actor), 1.0 (multiplier), which satisfies the two-timescale
    conditions; ``multiplier``: only the multiplier's step decays (p = 1), so lambda moves fast
    while the policies change and settles as they do."""
    decay_updates: int = 1000
    """Updates after which a decaying step size has fallen by 2^p."""
    multiplier_delay: int = 0
    """Updates during which the multipliers stay at lambda_init while their estimate (and its
    EMA) runs, so that the policies learn to play before the constraint moves: a multiplier
    that rises while an agent is still learning can freeze it in a policy that has given up
    (docs/algorithm.md, "8. A multiplier that waits"). 0: the paper."""

    @property
    def actor_lr(self) -> float:
        if self.lr_actor is not None:
            return self.lr_actor
        return 1e-2 if self.algo == "maddpg" else 5e-3

    @property
    def n_agents(self) -> int:
        return self.adversaries + self.good

    @property
    def constrained(self) -> bool:
        return self.algo == "rc-maddpg"

    @property
    def cvar(self) -> bool:
        """RC-MADDPG constraining CVaR (the augmented-state penalised critic and a learned nu)."""
        return self.constrained and self.risk == "cvar"

    def deltas(self) -> np.ndarray:
        return self._per_agent(self.delta)

    def lambda_inits(self) -> np.ndarray:
        return self._per_agent(self.lambda_init)

    def _per_agent(self, values: tuple[float, ...]) -> np.ndarray:
        """One value per agent from one value for every agent or one per agent."""
        d = np.asarray(values, np.float64)
        return np.broadcast_to(d, (self.n_agents,)) if d.size == 1 else d


    def validate(self) -> "Config":
        """Check every field's type and range; raise ConfigError naming the first bad one and
        what is allowed. Choice fields accept exactly their listed values."""
        hints = typing.get_type_hints(Config)
        for f in dataclasses.fields(self):
            _check_type(f.name, getattr(self, f.name), hints[f.name])

        def need(ok, msg):
            if not ok:
                raise ConfigError(msg)

        def need_per_agent(name):  # one value for every agent, or one per agent (_per_agent)
            size = len(getattr(self, name))
            need(size in (1, self.n_agents),
                 f"{_flag(name)} needs 1 value or {self.n_agents} (one per agent, adversaries first), got {size}")

        for name in ("adversaries", "good", "episodes", "seeds", "batch_size", "buffer_size",
                     "train_every", "hidden", "start_states", "variance_samples", "pid_delay",
                     "decay_updates", "rollout_states", "rollout_samples"):
            need(getattr(self, name) >= 1, f"{_flag(name)} must be an integer >= 1, got {getattr(self, name)!r}")
        need(self.seed >= 0, f"--seed must be >= 0, got {self.seed}")
        need(self.obstacles is None or self.task == "predator-prey",
             "--obstacles is only used with --task predator-prey")
        need(self.obstacles is None or self.obstacles >= 0,
             f"--obstacles must be an integer >= 0, got {self.obstacles}")
        need(self.rollout_samples >= 2, f"--rollout-samples must be >= 2 (a variance needs two rollouts), got {self.rollout_samples}")
        need(self.actor_variance in ("action", "choice") or self.variance_samples >= 2,
             f"--actor-variance {self.actor_variance} needs --variance-samples >= 2, got {self.variance_samples}")
        need(self.actor_variance != "choice" or self.action_head == "gumbel",
             "--actor-variance choice needs --action-head gumbel (a discrete choice)")
        need(self.gaussian_std == "fixed" or self.action_head == "gaussian",
             "--gaussian-std learned needs --action-head gaussian")
        need(self.warmup >= 0, f"--warmup must be >= 0, got {self.warmup}")
        need(self.multiplier_delay >= 0, f"--multiplier-delay must be >= 0, got {self.multiplier_delay}")
        need(self.warmup <= self.buffer_size, f"--warmup ({self.warmup}) cannot exceed --buffer-size ({self.buffer_size})")
        need(self.train_every <= self.buffer_size, f"--buffer-size ({self.buffer_size}) must hold at least one round "
             f"of --train-every ({self.train_every}) frames: a round stores all its frames at once")
        need(0.0 <= self.gamma < 1.0, f"--gamma must be in [0, 1), got {self.gamma}")
        need(0.0 < self.tau <= 1.0, f"--tau must be in (0, 1], got {self.tau}")
        need(0.0 < self.cvar_alpha <= 1.0, f"--cvar-alpha must be in (0, 1], got {self.cvar_alpha}")
        need(not self.cvar or self.constraint == "target",
             "--risk cvar acts through the penalised critic: it needs --constraint target")
        for name in ("lr_critic", "lr_lambda", "lr_nu"):
            need(getattr(self, name) > 0, f"{_flag(name)} must be > 0, got {getattr(self, name)}")
        need(self.actor_lr > 0, f"--lr-actor must be > 0, got {self.lr_actor}")
        for name in ("grad_clip", "exploration_std", "logit_reg", "pid_kp", "pid_ki", "pid_kd"):
            need(getattr(self, name) >= 0, f"{_flag(name)} must be >= 0, got {getattr(self, name)}")
        need(self.lambda_max > 0, f"--lambda-max must be > 0, got {self.lambda_max}")
        lam = np.asarray(self.lambda_init, np.float64)
        need_per_agent("lambda_init")
        need(bool(np.all((0 <= lam) & (lam <= self.lambda_max))),
             f"--lambda-init must be in [0, lambda-max={self.lambda_max}], got {list(self.lambda_init)}")
        need(0 < self.pid_ema <= 1, f"--pid-ema must be in (0, 1], got {self.pid_ema}")
        need(0 <= self.margin < 1, f"--margin must be in [0, 1), got {self.margin}")
        need(0 < self.variance_ema <= 1, f"--variance-ema must be in (0, 1], got {self.variance_ema}")
        if self.constrained:
            d = np.asarray(self.delta, np.float64)
            need_per_agent("delta")
            need(bool(np.all(np.isfinite(d))), f"--delta must be finite, got {list(self.delta)}")
            need(self.cvar or bool(np.all(d >= 0)), f"--delta must be >= 0 (a variance's bound), got {list(self.delta)}")
        else:
            need(len(self.delta) == 0, "--delta is only used with --algo rc-maddpg")
        return self

    def check_cadence(self, episode_steps: int) -> None:
        """Raise ConfigError unless rounds of ``train_every`` frames tile episodes of
        ``episode_steps`` frames and the run's length (the environment's episode length)."""
        if not (self.train_every % episode_steps == 0 or episode_steps % self.train_every == 0):
            raise ConfigError(f"--train-every must divide the episode length {episode_steps} or be a multiple "
                              f"of it, got {self.train_every}")
        if (self.episodes * episode_steps) % self.train_every:
            raise ConfigError(f"--episodes x {episode_steps} (the episode length) must be a multiple of "
                              f"--train-every ({self.train_every}); got {self.episodes} episodes")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check_type(name: str, value, hint) -> None:
    """Raise ConfigError unless ``value`` is of the field's annotated type: a Literal's listed
    values, bool, int (not bool), float (int accepted), an optional float, a tuple of floats."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    number = (int, float, np.integer, np.floating)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"unknown {_flag(name)} {value!r}; allowed: {', '.join(map(str, args))}")
        return
    if hint is bool:
        ok = isinstance(value, (bool, np.bool_))
    elif hint is int:
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    elif hint is float:
        ok = isinstance(value, number) and not isinstance(value, (bool, np.bool_))
    elif args and type(None) in args:  # int | None, float | None
        if value is not None:
            _check_type(name, value, next(a for a in args if a is not type(None)))
        return
    else:  # tuple[float, ...]
        ok = isinstance(value, tuple) and all(isinstance(v, number) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ConfigError(f"{_flag(name)} must be of type {getattr(hint, '__name__', hint)}, got {value!r}")
