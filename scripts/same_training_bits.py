"""Whether two checkouts train bit for bit alike: short runs of several configurations (MADDPG,
RC-MADDPG's target mode and the demo's variant, Predator-Prey), their final actors, critics and
multipliers written to one .npz per checkout, then compared.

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

CONFIGS = {
    "maddpg": dict(algo="maddpg"),
    "demo-variant": dict(algo="rc-maddpg", delta=(0.01,), constraint="actor", actor_variance="step",
                         variance_critic="direct", variance_estimate="rollout", multiplier="normalised"),
    "target": dict(algo="rc-maddpg", delta=(0.01,)),
    "predator-prey": dict(algo="maddpg", task="predator-prey", adversaries=2),
}


def trained_bits(kw: dict) -> np.ndarray:
    cfg = Config(episodes=60, buffer_size=2000, warmup=400, batch_size=32, hidden=16, train_every=25, seeds=2, **kw)
    tr = Trainer(cfg)
    runs = jax.jit(jax.vmap(tr.init))(jnp.arange(cfg.seeds))
    runs, _, _ = jax.jit(tr.train_chunk, static_argnums=2)(runs, jnp.int32(0), tr.total_rounds)
    leaves = jax.tree_util.tree_leaves((runs.actors, runs.critics, runs.lam))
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
                print(f"{name:<14} {'identical' if np.array_equal(x, other[name]) else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
