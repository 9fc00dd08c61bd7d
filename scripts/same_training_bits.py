"""Whether two checkouts train bit for bit alike: short runs of several configurations (MADDPG,
the project's method, the paper's literal mechanism, CVaR, the gaussian head's step term,
Predator-Prey), their final actors, critics and multipliers written to one .npz per checkout,
then compared. Every risk option is spelled out, so that checkouts whose defaults differ
train the same configurations.

    PYTHONPATH=/path/to/old/src python scripts/same_training_bits.py /tmp/old.npz
    PYTHONPATH=src python scripts/same_training_bits.py /tmp/new.npz --compare /tmp/old.npz

Run it from outside the checkouts' src (or with PYTHONPATH first) so that each imports its own.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.algos import Config, Trainer

LITERAL = dict(algo="rc-maddpg", delta=(0.01,), constraint="target", actor_variance="action",
               variance_critic="second-moment", variance_estimate="critic", multiplier="gradient", lr_lambda=1e-3,
               lambda_init=(0.0,), lambda_max=100.0, variance_ema=1.0, margin=0.0, multiplier_delay=0,
               schedule="constant")
CONFIGS = {
    "maddpg": dict(algo="maddpg"),
    "method": dict(LITERAL, constraint="actor", actor_variance="choice", variance_critic="direct",
                   variance_estimate="rollout", multiplier="normalised", lr_lambda=0.1, lambda_init=(30.0, 0.0),
                   lambda_max=300.0, variance_ema=0.05, margin=0.25, multiplier_delay=2, schedule="decay"),
    "literal": LITERAL,
    "cvar": dict(LITERAL, risk="cvar", delta=(-1.0,), variance_estimate="rollout", multiplier="normalised",
                 lr_lambda=0.01, lambda_max=1.0, variance_ema=0.05),
    "gaussian-step": dict(LITERAL, dynamics="mpe2", action_head="gaussian", gaussian_std="learned",
                          constraint="actor", actor_variance="step", variance_critic="direct",
                          variance_estimate="rollout", multiplier="normalised", lr_lambda=0.03, variance_ema=0.05,
                          margin=0.25),
    "predator-prey": dict(algo="maddpg", task="predator-prey", adversaries=2),
}


def trained_bits(kw: dict) -> np.ndarray:
    cfg = Config(episodes=60, buffer_size=2000, warmup=400, batch_size=32, hidden=16, train_every=25, seeds=2, **kw)
    tr = Trainer(cfg)
    runs = jax.jit(jax.vmap(tr.init))(jnp.arange(cfg.seeds))
    runs, _, _ = jax.jit(tr.train_chunk, static_argnums=2)(runs, jnp.int32(0), tr.total_rounds)
    critics = runs.critics if isinstance(runs.critics, dict) else {  # checkouts before 0.3 kept them in fields
        name: getattr(runs.critics, name) for name in ("q", "moment", "penalised") if getattr(runs.critics, name)}
    lam = None if kw["algo"] == "maddpg" else (runs.risk.lam if hasattr(runs, "risk") else runs.lam)
    leaves = jax.tree_util.tree_leaves((runs.actors, [critics[k] for k in sorted(critics)], lam))
    return np.concatenate([np.asarray(x).ravel().astype(np.float64) for x in leaves])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="the .npz to write")
    parser.add_argument("--compare", help="an .npz written by another checkout")
    a = parser.parse_args()
    bits = {name: trained_bits(kw) for name, kw in CONFIGS.items()}
    np.savez(a.out, **bits)
    if a.compare:
        with np.load(a.compare) as other:
            for name, x in bits.items():
                same = x.shape == other[name].shape and np.array_equal(x, other[name])
                print(f"{name:<14} {'identical' if same else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
