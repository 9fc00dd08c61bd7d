"""The paper's protocol as data: its settings (``Protocol``, a reproduction's protocol.json)
and the presets (docs/algorithm.md, "Protocol"). :mod:`riskmarl.experiments.reproduce` runs
it; the names of its files and folders are :mod:`riskmarl.experiments.layout`'s.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Literal

from riskmarl import envs
from riskmarl.algos import Config, make
from riskmarl.algos.config import METHOD_FIELDS, choices
from riskmarl.errors import UsageError
from riskmarl.experiments.evaluate import EvalSettings

# protocol.json before 0.3 named each RC-MADDPG stage by its constraint mode, on the paper's
# mechanism (Config's defaults then) with the protocol's training settings over it
LEGACY_MODES = ("target", "actor")
HeldFor = Literal["all", "adversaries", "good"]


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Every setting that decides a reproduction's numbers (``protocol.json``'s ``settings``)."""

    scenarios: tuple[tuple[int, int], ...]
    """(N adversaries, M good agents) of every scenario."""
    seeds: int
    """Training seeds seed..seed+seeds-1 per scenario and algorithm (every algorithm the same seeds)."""
    episodes: int
    """Training episodes per seed, for MADDPG and RC-MADDPG alike."""
    methods: tuple[str, ...]
    """RC-MADDPG's methods (Config.method), one stage each, the first the protocol's own."""
    bootstrap_at_time_limit: bool
    """Config.bootstrap_at_time_limit of both algorithms."""
    training: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Further Config fields of both algorithms (a risk option only of RC-MADDPG's stages, over
    each method's value; the rest are Config's defaults)."""
    eval_episodes: int = 1000
    """Evaluation episodes per seed (return_mean, return_var_total)."""
    eval_start_states: int = EvalSettings.start_states
    """Start states S of ``vor``."""
    eval_rollouts: int = EvalSettings.rollouts
    """Rollouts K per start state of ``vor``."""
    eval_continuing_steps: int = 200
    """Length of the ``vor_continuing`` rollouts."""
    eval_seed: int = 12345
    """Seed of the evaluation key (the same for every algorithm: common start states)."""
    chunk_episodes: int = 400
    """Episodes per metrics row (the resolution of the learning curves)."""
    seed: int = 0
    """The first training seed."""
    control: bool = True
    """Also train the first method (every constraint mode of a protocol from before 0.3) with its
    multiplier held at 0 (the control: the same critics,
    step sizes and seeds without the constraint), so that the report shows what the
    constraint itself changes."""
    frontier: tuple[float, ...] = ()
    """The reward-risk frontier (``riskmarl frontier``): RC-MADDPG once per multiplier value,
    held fixed, instead of the learned multiplier and its control."""
    lambda_init: tuple[float, float] | None = None
    """Where RC-MADDPG's learned multipliers start, per team: (adversaries, good agents); None:
    the method's (Config.lambda_init, one value per agent)."""
    held_for: HeldFor = "all"
    """The agents whose multiplier the frontier holds at each value; the others' is held at 0
    (a frontier per team tells what one team's constraint costs it while the other plays free)."""

    @property
    def task(self) -> str:
        """The environment (Config.task, a training setting; Keep-Away unless overridden)."""
        return self.training.get("task", "keepaway")

    @property
    def modes(self) -> tuple[str, ...]:
        """The RC-MADDPG stages' names: the methods (or a protocol.json's constraint modes from before 0.3)."""
        return self.methods

    def config(self, scenario: tuple[int, int], algo: str, mode: str | None = None, delta=(),
               lam: float | None = None) -> Config:
        """The Config of all seeds of one (scenario, algorithm); ``mode``: the method (``modes``);
        ``lam``: the multiplier held there."""
        n, m = scenario
        base = dict(algo=algo, adversaries=n, good=m, episodes=self.episodes, seed=self.seed, seeds=self.seeds,
                    bootstrap_at_time_limit=self.bootstrap_at_time_limit)
        if algo == "maddpg":
            # the bound's reference, the literature's MADDPG, whatever RC-MADDPG's settings: so
            # every protocol of the same scenarios, seeds and training trains the same MADDPG
            return Config(**base, **{k: v for k, v in self.training.items() if k not in RC_ONLY})
        method = {"method": "literal", "constraint": mode} if mode in LEGACY_MODES else {"method": mode}
        if self.lambda_init is not None:
            method["lambda_init"] = self.team_values(scenario, *self.lambda_init)
        cfg = Config(**base, delta=tuple(delta), **{**method, **self.training}).resolved()
        if lam is None:
            return cfg
        return dataclasses.replace(cfg, multiplier="fixed", lambda_init=self.held_lambdas(scenario, lam),
                                   lambda_max=max(float(lam), cfg.lambda_max))

    def held_lambdas(self, scenario: tuple[int, int], lam: float) -> tuple[float, ...]:
        """The multiplier per agent (adversaries first) of a point held at ``lam``."""
        return self.team_values(scenario, lam if self.held_for != "good" else 0.0,
                                lam if self.held_for != "adversaries" else 0.0)

    @staticmethod
    def team_values(scenario: tuple[int, int], adversaries: float, good: float) -> tuple[float, ...]:
        """One value per agent (adversaries first) from one per team; one for all if they agree."""
        if adversaries == good:
            return (float(adversaries),)
        n, m = scenario
        return (float(adversaries),) * n + (float(good),) * m

    def but_seeds(self) -> dict:
        """Every setting (to_json) but which seeds: equal for the same protocol at other seeds."""
        return {k: v for k, v in self.to_json().items() if k not in ("seed", "seeds")}

    def seeds_overlap(self, other: "Protocol") -> bool:
        return self.seed < other.seed + other.seeds and other.seed < self.seed + self.seeds

    def evaluation(self) -> dict:
        """What an evaluation's figures depend on: its settings and its key's seed."""
        return {**self.eval_settings(), "eval_seed": self.eval_seed}

    def eval_settings(self) -> dict:
        """Keyword arguments of ``evaluate_runs`` (the fields of EvalSettings)."""
        return {"episodes": self.eval_episodes, "start_states": self.eval_start_states,
                "rollouts": self.eval_rollouts, "continuing_steps": self.eval_continuing_steps}

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["scenarios"] = [list(s) for s in self.scenarios]
        d["methods"] = list(self.methods)
        d["frontier"] = list(self.frontier)
        d["lambda_init"] = None if self.lambda_init is None else list(self.lambda_init)
        # a training setting at Config's default is the same protocol whether given or not
        defaults = {f.name: f.default for f in dataclasses.fields(Config)}
        d["training"] = {k: v for k, v in self.training.items() if v != defaults.get(k)}
        return d

    @classmethod
    def from_json(cls, d: dict) -> "Protocol":
        d = {"seed": 0, "control": False, "frontier": (), "held_for": "all", **d}
        if "constraint" in d:  # before 0.3 (CHANGELOG): constraint modes on the paper's mechanism
            d.setdefault("lambda_init", (0.0, 0.0))
            constraint = d.pop("constraint")
            d["methods"] = LEGACY_MODES if constraint == "both" else (constraint,)
            if d.pop("critic_sees_time", False):
                raise UsageError("this protocol.json trained critics that saw the time, an option removed in 0.3 "
                                 "(last in commit f64251e)")
        lam = d.get("lambda_init")
        return cls(**{**d, "scenarios": tuple(tuple(s) for s in d["scenarios"]), "frontier": tuple(d["frontier"]),
                      "methods": tuple(d["methods"]), "lambda_init": None if lam is None else tuple(lam)})

    def validate(self) -> "Protocol":
        """Raise UsageError for a bad setting, before anything is written."""
        if not self.scenarios:
            raise UsageError("--scenarios needs at least one N,M")
        unknown = set(self.training) - {f.name for f in dataclasses.fields(Config)}
        if unknown:
            raise UsageError(f"unknown training settings: {', '.join(sorted(unknown))}")
        allowed = choices("method") + LEGACY_MODES
        if not self.methods or any(m not in allowed for m in self.methods) or len(set(self.methods)) != len(self.methods):
            raise UsageError(f"--methods needs distinct methods of {', '.join(choices('method'))}; "
                             f"got {' '.join(self.methods) or 'none'}")
        if self.seed < 0:
            raise UsageError(f"--seed must be >= 0, got {self.seed}")
        if any(not lam >= 0 for lam in self.frontier) or len(set(self.frontier)) != len(self.frontier):
            raise UsageError(f"--lambdas must be distinct values >= 0, got {list(self.frontier)}")
        if self.lambda_init is not None and (len(self.lambda_init) != 2 or not all(v >= 0 for v in self.lambda_init)):
            raise UsageError(f"--lambda-init needs 2 values >= 0 (adversaries, good agents), got {list(self.lambda_init)}")
        if self.held_for not in typing.get_args(HeldFor):
            raise UsageError(f"--held-for must be all, adversaries or good, got {self.held_for!r}")
        for s in self.scenarios:
            trainer = make(self.config(s, "maddpg"))
            for mode in self.modes:
                make(self.config(s, "rc-maddpg", mode, (0.0,)))
            EvalSettings(**self.eval_settings()).validate(trainer.T)
            train_every = trainer.cfg.train_every
            if self.chunk_episodes < 1 or (self.chunk_episodes * trainer.T) % train_every:
                raise UsageError(f"chunk_episodes x {trainer.T} (the episode length) must be a positive multiple "
                                 f"of train_every ({train_every}), got {self.chunk_episodes}")
        return self


PRESETS: dict[str, Protocol] = {
    # docs/algorithm.md, "Protocol": the paper's scenarios, seeds, length and evaluation, with the
    # project's method (and its control) and the paper's mechanism as written beside it
    "paper": Protocol(
        scenarios=((1, 1), (1, 2), (2, 1), (2, 2)), seeds=30, episodes=60_000, methods=("noise", "literal"),
        bootstrap_at_time_limit=True,
    ),
    # 1v1 with 1/6 of the paper's training: the method and its control, a few minutes
    "demo": Protocol(
        scenarios=((1, 1),), seeds=3, episodes=10_000, methods=("noise",), bootstrap_at_time_limit=True,
        chunk_episodes=200,
    ),
    # For tests and smoke runs: seconds, not learning.
    "tiny": Protocol(
        scenarios=((1, 1),), seeds=2, episodes=60, methods=("literal",), bootstrap_at_time_limit=True,
        training={"buffer_size": 2000, "warmup": 400, "batch_size": 32, "hidden": 16, "train_every": 25},
        eval_episodes=8, eval_start_states=4, eval_rollouts=4, eval_continuing_steps=50, chunk_episodes=20,
        control=False,
    ),
}

# Training settings that are RC-MADDPG's (and its control's): MADDPG's stage, the reference,
# leaves them at Config's defaults.
RC_ONLY = tuple(f.name for f in METHOD_FIELDS) + ("decay_updates", "term_states", "term_rollouts")

# Overrides that go into Protocol.training rather than a Protocol field of their own (lambda_init is
# one, per team)
TRAINING_OVERRIDES = ("task", "obstacles", "buffer_size", "warmup", "batch_size", "hidden",
                      "train_every") + tuple(n for n in RC_ONLY if n != "lambda_init")


def resolve(preset: str, overrides: dict[str, Any]) -> Protocol:
    """The preset with the given overrides (None = keep the preset's value) applied."""
    if preset not in PRESETS:
        raise UsageError(f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
    base = PRESETS[preset]
    given = {k: v for k, v in overrides.items() if v is not None}
    training = {**base.training, **{k: given.pop(k) for k in TRAINING_OVERRIDES if k in given}}
    task = training.get("task", "keepaway")
    if envs.is_jaxmarl(task):  # one scenario, the task's own counts
        own = envs.counts(task)
        asked = tuple(parse_scenario(s, fewest=0) for s in given.get("scenarios", ()))
        if asked and asked != (own,):
            raise UsageError(f"{task} has {own[0]} adversaries and {own[1]} good agents, so its only scenario is "
                             f"{own[0]},{own[1]}; leave --scenarios out")
        given["scenarios"] = (own,)
    elif "scenarios" in given:
        given["scenarios"] = tuple(parse_scenario(s) for s in given["scenarios"])
    fields = {f.name for f in dataclasses.fields(Protocol)}
    unknown = set(given) - fields
    if unknown:
        raise UsageError(f"unknown settings: {', '.join(sorted(unknown))}")
    return dataclasses.replace(base, training=training, **given).validate()


def parse_scenario(text, fewest: int = 1) -> tuple[int, int]:
    """``"2,1"`` (or a pair) -> (2, 1): N adversaries, M good agents; N >= ``fewest`` (a JaxMARL
    task may have none)."""
    parts = text.split(",") if isinstance(text, str) else list(text)
    try:
        n, m = (int(p) for p in parts)
    except ValueError:
        raise UsageError(f"a scenario is N,M (adversaries,good agents), e.g. 1,2; got {text!r}") from None
    if n < fewest or m < 1:
        raise UsageError(f"a scenario needs N >= {fewest} and M >= 1, got {text!r}")
    return n, m
