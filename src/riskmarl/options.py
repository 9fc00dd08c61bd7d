"""The configuration options of ``riskmarl train`` in groups, made from ``Config``'s fields.

``Config`` stays one flat dataclass; here its fields are sorted into the groups that
``riskmarl train --help`` shows (a field no group names lands in "other"), each with its
docstring as plain text for its help. ``TrainConfig`` is the command's argument;
``TrainConfig.config()`` gives the Config.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
import textwrap
import typing
from typing import Annotated

import tyro

from riskmarl import envs
from riskmarl.algos import Config
from riskmarl.algos.config import METHOD_FIELDS
from riskmarl.errors import ConfigError

def check_command_line(cfg: Config) -> Config:
    """``cfg``, unless it combines options that the command line refuses: the Gaussian head
    with the classic dynamics (its help says: use with mpe2). The head's actions in [0,1]^5
    are mpe2's continuous action space; the classic dynamics are the paper's, driven by the
    gumbel head's soft one-hot actions (docs/algorithm.md, "Gaussian head"). Python code may
    still build that Config."""
    if cfg.action_head == "gaussian" and cfg.dynamics == "classic" and not envs.is_jaxmarl(cfg.task):
        raise ConfigError("--action-head gaussian needs --dynamics mpe2: its actions in [0,1]^5 are mpe2's "
                          "continuous ones; the classic dynamics take the gumbel head's soft one-hot actions")
    return cfg


# shown in the command's main option box, beside --out and the run's own options
RUN = ("algo", "method", "delta", "episodes", "seeds", "seed")
GROUPS = {
    "environment": ("task", "adversaries", "good", "obstacles", "dynamics"),
    "MADDPG": ("gamma", "lr_critic", "lr_actor", "tau", "batch_size", "buffer_size", "warmup", "train_every",
               "hidden", "grad_clip", "logit_reg", "action_head", "exploration_std", "gaussian_std",
               "bootstrap_at_time_limit"),
    "risk": ("risk", "cvar_alpha", "lr_nu", "constraint", "actor_variance", "variance_critic", "variance_samples",
             "variance_estimate", "start_states", "rollout_states", "rollout_samples", "term_states", "term_rollouts",
             "schedule", "decay_updates"),
    "multiplier": ("multiplier", "lr_lambda", "lambda_init", "lambda_max", "variance_ema", "margin",
                   "multiplier_delay"),
}
GROUP_HELP = {
    "environment": "the task and its agents",
    "MADDPG": "the learner of both algorithms (defaults: the openai/maddpg reference)",
    "risk": "rc-maddpg: the risk measure and how it is estimated and penalised (default: --method's)",
    "multiplier": "rc-maddpg: the Lagrange multiplier lambda_i on the slowest timescale (default: --method's)",
    "other": "options of Config not sorted into a group",
}
# what --help says instead of "(default: ...)" where the default says nothing useful
DEFAULT_TEXT = {
    "delta": "(rc-maddpg needs it)",
    "adversaries": "(default: 1; a jaxmarl task's own)",
    "good": "(default: 1; a jaxmarl task's own)",
    "lr_actor": "(default: by --algo, as said)",
    "method": "(default: noise; step with --action-head gaussian; cvar with --risk cvar)",
    **{f.name: "(default: the method's)" for f in METHOD_FIELDS},
}


# options whose value may be left to the task: None on the command line, the task's count in the Config
TASK_COUNTS = ("adversaries", "good")
METAVAR = {"task": "{" + ",".join(envs.TASKS) + f",{envs.PREFIX}NAME}}"}


def field_docs(cls) -> dict[str, str]:
    """Each dataclass field's docstring (the string after it in the class body), as plain text:
    one paragraph, ``code`` marks dropped."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for field, doc in zip(body, body[1:]):
        if isinstance(field, ast.AnnAssign) and isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant):
            docs[field.target.id] = plain(doc.value.value)
    return docs


def plain(text: str) -> str:
    """Help text without reStructuredText marks, on one line."""
    return re.sub(r"``([^`]*)``", r"\1", " ".join(text.split()))


def _option(field: dataclasses.Field, hint, doc: str):
    """The spec of an option's field, made from a Config field, with the help --help shows."""
    markers = []
    if field.name in TASK_COUNTS:
        hint = hint | None
    if type(None) in typing.get_args(hint):  # float | None: None means "the algorithm's default"
        markers.append(tyro.conf.DisallowNone)
    arg = tyro.conf.arg(help=doc, help_behavior_hint=DEFAULT_TEXT.get(field.name), metavar=METAVAR.get(field.name))
    default = (dataclasses.field(default_factory=field.default_factory) if field.default is dataclasses.MISSING
               else dataclasses.field(default=None if field.name in TASK_COUNTS else field.default))
    return field.name, Annotated[(hint, *markers, arg)], default


def _train_config():
    hints = typing.get_type_hints(Config)
    fields = {f.name: f for f in dataclasses.fields(Config)}
    docs = field_docs(Config)
    option = lambda name: _option(fields[name], hints[name], docs.get(name, ""))  # noqa: E731
    grouped = set(RUN).union(*GROUPS.values())
    groups = {title: names for title, names in {**GROUPS, "other": tuple(n for n in fields if n not in grouped)}.items()
              if names}
    options = [option(n) for n in RUN]
    for title, names in groups.items():
        group = dataclasses.make_dataclass(title, [option(n) for n in names], frozen=True)
        marks = (tyro.conf.OmitArgPrefixes, tyro.conf.arg(name=title, help=GROUP_HELP[title]))
        options.append((title, Annotated[(group, *marks)], dataclasses.field(default_factory=group)))

    def config(self) -> Config:
        """The Config these options give, the agent counts left out the task's (``envs.counts``);
        ConfigError for a combination the command refuses though Config allows it
        (:func:`check_command_line`)."""
        values = {n: getattr(self, n) for n in RUN}
        for title in groups:
            values.update(dataclasses.asdict(getattr(self, title)))
        values["adversaries"], values["good"] = envs.counts(values["task"], values["adversaries"], values["good"])
        return check_command_line(Config(**values))

    return dataclasses.make_dataclass("TrainConfig", options, frozen=True, namespace={"config": config})


TrainConfig = _train_config()
