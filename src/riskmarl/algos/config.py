"""The training configuration: one dataclass, a docstring per field, validated before use.

MADDPG's defaults are the openai/maddpg reference (docs/algorithm.md, "MADDPG"). RC-MADDPG's
risk part comes from a named method (``riskmarl.algos.methods``): a field left at None takes
the method's value, a field given replaces it. Every field is a flag of ``riskmarl train``,
and the choice lists below are the only place each is spelled (the command line, the
protocol and the options derive theirs from here).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Literal

import numpy as np

from riskmarl.algos.actor_terms import ROLLOUT_TERMS
from riskmarl.algos.methods import METHODS, default_method
from riskmarl.envs import PREFIX, TASKS, is_jaxmarl
from riskmarl.errors import ConfigError

INT32_MAX = 2**31 - 1
"""The largest replay slot and frame count: the training program counts both in int32."""

Task = Literal[tuple(TASKS)]
"""The built-in environments (``riskmarl.envs.TASKS``); ``Config.task`` also takes ``jaxmarl:<name>``."""
Algo = Literal["maddpg", "rc-maddpg"]
Method = Literal["noise", "choice", "step", "literal", "cvar"]
Risk = Literal["variance", "cvar"]
Dynamics = Literal["classic", "mpe2"]
ActionHead = Literal["gumbel", "gaussian"]
GaussianStd = Literal["fixed", "learned"]
Constraint = Literal["target", "actor", "noise"]
VarianceCritic = Literal["second-moment", "direct"]
ActorTerm = Literal["action", "step", "choice", "pathwise", "likelihood"]
Estimate = Literal["critic", "rollout"]
Multiplier = Literal["gradient", "normalised", "fixed"]
Schedule = Literal["constant", "decay"]


@dataclasses.dataclass(frozen=True)
class Config:
    """One training run (all its seeds). None: the method's value (``riskmarl.algos.methods``)."""

    algo: Algo = "maddpg"
    """``maddpg`` (risk-neutral) or ``rc-maddpg`` (risk-constrained)."""
    method: Method | None = None
    """rc-maddpg's method, a named setting of every risk option below (docs/algorithm.md,
    "Methods"): ``noise`` (the default: the project's method; the multiplier steers each agent's
    own action noise, from a Monte Carlo estimate, waiting and aiming under the bound),
    ``choice`` (the previous method: the variance of each agent's own discrete choice in its
    actor loss), ``step`` (the default with ``--action-head gaussian``: the variance of its
    sampled noise), ``cvar`` (the default with ``--risk cvar``) or ``literal`` (the paper's
    Algorithm 1 as written: it diverges). An option given on its own replaces the method's value."""
    risk: Risk = "variance"
    """rc-maddpg's constrained risk measure: ``variance`` = the variance of return (the paper),
    vor_i <= delta_i; ``cvar`` = CVaR_alpha of the discounted 25-step return, the mean of its
    worst ``cvar_alpha``-fraction, CVaR_i >= delta_i (the supplement; Chow et al. 2018): a bound
    from below in the return's units, so usually negative (docs/algorithm.md, "CVaR")."""
    cvar_alpha: float = 0.1
    """CVaR's tail fraction alpha in (0, 1]: the worst alpha-fraction of the returns."""
    lr_nu: float = 0.01
    """Step of each agent's learned VaR variable nu (``--risk cvar``; the supplement's 0.01)."""
    task: str = "keepaway"
    """The environment (``riskmarl.envs.TASKS``): ``keepaway`` (MPE's simple_push),
    ``physical-deception`` (simple_adversary), ``predator-prey`` (simple_tag), or ``jaxmarl:<name>``,
    a JaxMARL MPE task (e.g. ``jaxmarl:MPE_simple_spread_v3``; ``pip install 'riskmarl[jaxmarl]'``)
    with its own agent counts and physics (--dynamics does not apply)."""
    adversaries: int = 1
    """N, the number of adversaries (>= 1; physical-deception has exactly 1; a jaxmarl task's own, >= 0)."""
    good: int = 1
    """M, the number of good agents (>= 1; in physical-deception also the number of landmarks; a jaxmarl
    task's own)."""
    obstacles: int | None = None
    """L, predator-prey's obstacles (>= 0; default mpe2's 2); only with --task predator-prey."""
    dynamics: Dynamics = "classic"
    """Environment physics: ``classic`` (openai MPE, the paper's) or ``mpe2`` (Farama)."""
    action_head: ActionHead = "gumbel"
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
    """Gradient norm clip of each weight and bias array alone, as openai's clip_by_norm (0 disables)."""
    logit_reg: float = 1e-3
    """Weight of mean(logits^2) in the actor loss (reference)."""
    bootstrap_at_time_limit: bool = True
    """Bootstrap through the 25-step time limit as the reference does (critics then estimate an
    episode that continues). False masks the bootstrap at step 25 (finite-horizon return)."""
    exploration_std: float = 0.1
    """Std of the Gaussian exploration noise (gaussian head only); with ``gaussian_std="learned"``
    the std where each actor's learned std starts (its range is (0, 2 exploration_std))."""
    gaussian_std: GaussianStd = "fixed"
    """The gaussian head's noise: ``fixed`` at exploration_std (DDPG), or ``learned``: each actor
    also outputs its std per action dimension, so that a variance term can lower its own noise
    as the gumbel head does by sharpening its logits (docs/algorithm.md, "Continuous actions")."""
    delta: tuple[float, ...] = ()
    """The bound delta_i: one value for every agent, or one per agent in world order. The
    variance's upper bound (>= 0), or with ``--risk cvar`` CVaR's lower bound (any sign)."""
    constraint: Constraint | None = None
    """Where the constraint acts: ``target`` = Algorithm 1 line 9, the penalty in the actor's
    critic's target (a penalised critic); ``actor`` = a risk term in the actor loss
    (``actor_variance``); ``noise`` = no term: the multiplier sets the scale exp(-lambda_i) of
    agent i's own action noise, in every sample it draws (behaviour, rollouts, evaluation), so
    the policy moves from MADDPG's towards its deterministic action as long as the bound is
    violated (the variance or CVaR)."""
    actor_variance: ActorTerm | None = None
    """``actor`` mode's risk term (``riskmarl.algos.actor_terms``): ``choice`` (gumbel head) = the
    variance of Q over the agent's own discrete choice, exactly (one-hot actions weighted by
    softmax(logits)); ``step`` = Var_k Q(x, a_k) over ``variance_samples`` reparameterised samples
    of the agent's own action (any head); ``action`` = W(x, a) - Q(x, a)^2 at the policy's
    sampled action (the paper read literally; it rewards the variance the agent's own noise
    causes). In Keep-Away, deterministic given the joint action, the per-step terms summed
    along a trajectory are the return's variance. ``pathwise`` and ``likelihood`` (the variance
    or CVaR) = the measure's own Monte Carlo estimate over ``term_states`` x ``term_rollouts``
    fresh rollouts, differentiated through the simulator (first order) or by the likelihood
    ratio of the agent's own action noise (zeroth order); no critic enters."""
    variance_critic: VarianceCritic | None = None
    """``second-moment``: a critic of W = E[R^2 | x, a], variance W - Q^2 (the paper, Sobel's
    equation). ``direct``: a critic of Var[R | x, a] trained on the squared TD error
    (Sherstan et al. 2018), which avoids the cancellation in W - Q^2."""
    variance_estimate: Estimate | None = None
    """The multiplier's Lambda_hat(s0): ``critic`` = the critics' estimate at fresh start states
    (the paper); ``rollout`` = Monte Carlo, the variance of the discounted 25-step return over
    ``rollout_samples`` rollouts of the current policies from each of ``rollout_states`` fresh
    start states: the evaluated ``vor`` itself, unbiased. CVaR always uses rollouts."""
    start_states: int = 128
    """Fresh start states averaged in the critics' estimate Lambda_hat(s0)."""
    rollout_states: int = 16
    """Fresh start states of the ``rollout`` estimate of Lambda_hat(s0) (and of CVaR's)."""
    rollout_samples: int = 8
    """Rollouts per start state in the ``rollout`` estimate of Lambda_hat(s0) (>= 2)."""
    variance_samples: int = 4
    """Sampled joint actions K per state in the critics' variance estimate and the ``step`` term."""
    term_states: int = 16
    """Fresh start states of the rollout actor terms (``pathwise``, ``likelihood``), every update."""
    term_rollouts: int = 8
    """Rollouts per start state of the rollout actor terms (>= 3: the likelihood ratio's
    leave-one-out baseline is a variance of the others)."""
    multiplier: Multiplier | None = None
    """The multiplier's rule (``riskmarl.algos.multipliers``): ``gradient`` = projected gradient
    ascent on Lambda_hat - delta (the paper); ``normalised`` = the same on (Lambda_hat - delta) /
    delta clipped to [-1, 1], so lambda moves at most lr_lambda per update whatever the
    variance's scale; ``fixed`` = lambda held at lambda_init (a point of the reward-risk
    frontier; at 0, the control that trains like RC-MADDPG without the constraint)."""
    lr_lambda: float | None = None
    """Step size b of the Lagrange multiplier (the slowest timescale)."""
    lambda_init: tuple[float, ...] | None = None
    """Initial multiplier (with ``fixed``, the held one): one value for every agent, or one per
    agent in world order (adversaries first), as for ``delta``."""
    lambda_max: float | None = None
    """Upper end of the multiplier's projection interval [0, lambda_max]."""
    variance_ema: float | None = None
    """EMA rate of the estimate before the multiplier sees it (seeded by the first estimate;
    1 = none, the paper). A Monte Carlo estimate from a few start states is heavy-tailed."""
    margin: float | None = None
    """The multiplier's safety margin m in [0, 1): it steers its estimate to (1 - m) delta for
    the variance's bound, or delta + m |delta| for CVaR's bound from below, so that the final
    policies, which scatter between seeds around that point, fall under delta."""
    multiplier_delay: int | None = None
    """Updates during which the multipliers stay at lambda_init while their estimate's EMA runs,
    so that the policies learn to play before the constraint moves (docs/algorithm.md)."""
    schedule: Schedule | None = None
    """rc-maddpg's step sizes: ``constant``, or ``decay``: a_n = a_0 / (1 + n / decay_updates)^p
    with p = 0.6 (critic), 0.8 (actor), 1.0 (multiplier), which satisfies the two-timescale
    conditions. maddpg's are constant."""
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
    def constrained(self) -> bool:
        return self.algo == "rc-maddpg"

    @property
    def cvar(self) -> bool:
        """RC-MADDPG constraining CVaR (the augmented-state penalised critic and a learned nu)."""
        return self.constrained and self.risk == "cvar"

    def resolved(self) -> "Config":
        """This configuration with its method named and every risk option it leaves at None at
        the method's value (``methods.METHODS``; ``lambda_init`` there is per team: adversaries,
        good agents). MADDPG's stay None: it has no risk part."""
        if not self.constrained:
            return self
        method = self.method or default_method(self.risk, self.action_head)
        values = dict(METHODS[method])
        adversaries, good = values.pop("lambda_init")
        values["lambda_init"] = (adversaries,) if adversaries == good else (adversaries,) * self.adversaries + (good,) * self.good
        given = {f.name: getattr(self, f.name) for f in METHOD_FIELDS if getattr(self, f.name) is not None}
        return dataclasses.replace(self, method=method, **{**values, **given})

    def deltas(self) -> np.ndarray:
        return self._per_agent(self.delta)

    def lambda_inits(self) -> np.ndarray:
        return self._per_agent(self.lambda_init)

    def _per_agent(self, values: tuple[float, ...]) -> np.ndarray:
        """One value per agent from one value for every agent or one per agent."""
        d = np.asarray(values, np.float64)
        return np.broadcast_to(d, (self.n_agents,)) if d.size == 1 else d

    def validate(self) -> "Config":
        """The resolved configuration, every field's type and range checked; raise ConfigError
        naming the first bad one and what is allowed. Choice fields accept exactly their values."""
        hints = typing.get_type_hints(Config)
        for f in dataclasses.fields(self):
            _check_type(f.name, getattr(self, f.name), hints[f.name])
        if not self.constrained:
            need(len(self.delta) == 0, "--delta is only used with --algo rc-maddpg")
            given = [f.name for f in METHOD_FIELDS if getattr(self, f.name) is not None] + (["method"] if self.method else [])
            need(not given, f"{', '.join(map(_flag, given))}: only used with --algo rc-maddpg")
        c = self.resolved()
        need(c.task in TASKS or is_jaxmarl(c.task),
             f"unknown --task {c.task!r}; allowed: {', '.join(TASKS)}, {PREFIX}<name> (a JaxMARL MPE task)")
        fewest = 0 if is_jaxmarl(c.task) else 1  # a jaxmarl task may have no adversaries (simple_spread)
        need(c.adversaries >= fewest, f"--adversaries must be an integer >= {fewest}, got {c.adversaries!r}")
        for name in ("good", "episodes", "seeds", "batch_size", "buffer_size",
                     "train_every", "hidden", "start_states", "variance_samples", "decay_updates",
                     "rollout_states", "rollout_samples", "term_states", "term_rollouts"):
            need(getattr(c, name) >= 1, f"{_flag(name)} must be an integer >= 1, got {getattr(c, name)!r}")
        need(c.seed >= 0, f"--seed must be >= 0, got {c.seed}")
        need(c.obstacles is None or c.task == "predator-prey", "--obstacles is only used with --task predator-prey")
        need(c.obstacles is None or c.obstacles >= 0, f"--obstacles must be an integer >= 0, got {c.obstacles}")
        need(c.rollout_samples >= 2, f"--rollout-samples must be >= 2 (a variance needs two rollouts), "
             f"got {c.rollout_samples}")
        need(c.gaussian_std == "fixed" or c.action_head == "gaussian", "--gaussian-std learned needs --action-head gaussian")
        need(c.buffer_size <= INT32_MAX, f"--buffer-size must be at most {INT32_MAX:,} (replay slots are counted "
             f"in int32), got {c.buffer_size:,}")
        need(c.warmup >= 0, f"--warmup must be >= 0, got {c.warmup}")
        need(c.warmup <= c.buffer_size, f"--warmup ({c.warmup}) cannot exceed --buffer-size ({c.buffer_size})")
        need(c.train_every <= c.buffer_size, f"--buffer-size ({c.buffer_size}) must hold at least one round "
             f"of --train-every ({c.train_every}) frames: a round stores all its frames at once")
        need(0.0 <= c.gamma < 1.0, f"--gamma must be in [0, 1), got {c.gamma}")
        need(0.0 < c.tau <= 1.0, f"--tau must be in (0, 1], got {c.tau}")
        need(0.0 < c.cvar_alpha <= 1.0, f"--cvar-alpha must be in (0, 1], got {c.cvar_alpha}")
        for name in ("lr_critic", "lr_nu"):
            need(getattr(c, name) > 0, f"{_flag(name)} must be > 0, got {getattr(c, name)}")
        need(c.actor_lr > 0, f"--lr-actor must be > 0, got {c.lr_actor}")
        for name in ("grad_clip", "exploration_std", "logit_reg"):
            need(getattr(c, name) >= 0, f"{_flag(name)} must be >= 0, got {getattr(c, name)}")
        if c.constrained:
            need(c.constraint != "noise" or self.actor_variance is None,
                 "--actor-variance is a term of the actor loss (--constraint actor); --constraint noise has none "
                 "(e.g. --method choice for the choice term)")
            c._validate_risk()
        return c

    def _validate_risk(self) -> None:
        """The risk part's checks, on a resolved rc-maddpg configuration."""
        need(self.lr_lambda > 0, f"--lr-lambda must be > 0, got {self.lr_lambda}")
        need(self.lambda_max > 0, f"--lambda-max must be > 0, got {self.lambda_max}")
        need(len(self.delta) > 0, f"--delta needs 1 value or {self.n_agents} (one per agent, adversaries first), "
             "got 0: rc-maddpg bounds every agent's vor (its CVaR with --risk cvar) by delta_i, which has no "
             "default; e.g. half of a MADDPG run's vor (riskmarl evaluate prints it; riskmarl reproduce derives it)")
        for name in ("lambda_init", "delta"):
            size = len(getattr(self, name))
            need(size in (1, self.n_agents),
                 f"{_flag(name)} needs 1 value or {self.n_agents} (one per agent, adversaries first), got {size}")
        lam = np.asarray(self.lambda_init, np.float64)
        need(bool(np.all((0 <= lam) & (lam <= self.lambda_max))),
             f"--lambda-init must be in [0, lambda-max={self.lambda_max}], got {list(self.lambda_init)}")
        need(0 <= self.margin < 1, f"--margin must be in [0, 1), got {self.margin}")
        need(0 < self.variance_ema <= 1, f"--variance-ema must be in (0, 1], got {self.variance_ema}")
        need(self.multiplier_delay >= 0, f"--multiplier-delay must be >= 0, got {self.multiplier_delay}")
        d = np.asarray(self.delta, np.float64)
        need(bool(np.all(np.isfinite(d))), f"--delta must be finite, got {list(self.delta)}")
        need(self.cvar or bool(np.all(d >= 0)), f"--delta must be >= 0 (a variance's bound), got {list(self.delta)}")
        need(not self.cvar or self.constraint != "actor" or self.actor_variance in ROLLOUT_TERMS,
             "--risk cvar acts through its penalised critic (--constraint target, --method cvar), its agents' "
             f"own noise (--constraint noise) or a term without a critic in the actor loss (--actor-variance "
             f"{' or '.join(ROLLOUT_TERMS)})")
        if self.constraint == "actor":
            need(self.actor_variance is not None,
                 f"--constraint actor needs --actor-variance ({', '.join(choices('actor_variance'))})")
            need(self.actor_variance != "choice" or self.action_head == "gumbel",
                 "--actor-variance choice needs --action-head gumbel (a discrete choice); "
                 "for the gaussian head use --method step")
            need(self.actor_variance != "step" or self.variance_samples >= 2,
                 f"--actor-variance step needs --variance-samples >= 2, got {self.variance_samples}")
            need(self.actor_variance not in ROLLOUT_TERMS or self.term_rollouts >= 3,
                 f"--actor-variance {self.actor_variance} needs --term-rollouts >= 3, got {self.term_rollouts}")

    def check_cadence(self, episode_steps: int) -> None:
        """Raise ConfigError unless rounds of ``train_every`` frames tile episodes of
        ``episode_steps`` frames and the run's length (the environment's episode length), and
        the run outlasts its warm-up: a run that never updates would end "trained" with nothing learned."""
        if not (self.train_every % episode_steps == 0 or episode_steps % self.train_every == 0):
            raise ConfigError(f"--train-every must divide the episode length {episode_steps} or be a multiple "
                              f"of it, got {self.train_every}")
        if (self.episodes * episode_steps) % self.train_every:
            raise ConfigError(f"--episodes x {episode_steps} (the episode length) must be a multiple of "
                              f"--train-every ({self.train_every}); got {self.episodes} episodes")
        if self.episodes * episode_steps > INT32_MAX:
            raise ConfigError(f"--episodes x {episode_steps} (the episode length) must be at most {INT32_MAX:,} frames "
                              f"(frames are counted in int32), got {self.episodes * episode_steps:,}")
        if self.episodes * episode_steps < self.warmup:  # the first update comes at frame >= warmup
            raise ConfigError(f"--episodes {self.episodes} x {episode_steps} (the episode length) = "
                              f"{self.episodes * episode_steps:,} frames is within --warmup ({self.warmup:,} frames), "
                              f"so the run would train nothing: give at least "
                              f"{-(-self.warmup // episode_steps):,} episodes or a smaller --warmup")


METHOD_FIELDS = tuple(f for f in dataclasses.fields(Config) if f.default is None
                      and f.name not in ("method", "obstacles", "lr_actor"))
"""The risk options a method sets (None in Config: the method's value); MADDPG has none of them."""
if any(set(m) != {f.name for f in METHOD_FIELDS} for m in METHODS.values()):
    raise ImportError("every method of riskmarl.algos.methods must set every risk option of Config")


def choices(name: str) -> tuple[str, ...]:
    """The values a choice field of Config allows, in its declared order."""
    hint = typing.get_type_hints(Config)[name]
    literal = next(a for a in (hint, *typing.get_args(hint)) if typing.get_origin(a) is Literal)
    return typing.get_args(literal)


def need(ok: bool, msg: str) -> None:
    if not ok:
        raise ConfigError(msg)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check_type(name: str, value, hint) -> None:
    """Raise ConfigError unless ``value`` is of the field's annotated type: a Literal's listed
    values, bool, int (not bool), float (int accepted), str, a tuple of floats, or None where allowed."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    number = (int, float, np.integer, np.floating)
    if args and type(None) in args and origin is not Literal:  # X | None
        if value is not None:
            _check_type(name, value, next(a for a in args if a is not type(None)))
        return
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
    elif hint is str:
        ok = isinstance(value, str)
    else:  # tuple[float, ...]
        ok = isinstance(value, tuple) and all(isinstance(v, number) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ConfigError(f"{_flag(name)} must be of type {getattr(hint, '__name__', hint)}, got {value!r}")
