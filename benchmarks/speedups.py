"""Each pure-JAX speed-up of the training program measured on and off in one run.

For every speed-up the training program is compiled twice in one process, with it (as the
code is) and without it (the plain alternative patched in before tracing), and the two
programs' update rounds are timed alternately: the ratio off/on is the median of the
pairs' ratios, each timing the fastest of 5 runs of 10 rounds.

    python benchmarks/speedups.py                 # MADDPG 1v1 and 2v2, RC-MADDPG demo 1v1; 8 seeds
    python benchmarks/speedups.py --seeds 2 --pairs 2 --rounds 2   # smoke run

The speed-ups (docs/performance.md, "Speed-ups kept"):
- ``threefry``: riskmarl.prng's written-out Threefry-2x32-20 against jax.random's own
  (split, fold_in, randint, uniform, bernoulli, Gumbel and normal noise).
- ``own-action-split``: ``Trainer.own_action_values`` forms the actor loss's critic first
  layer as the batch input's product plus the own action's change, against the whole
  critic on the input with the own action replaced.
- ``xla-options``: riskmarl.experiments.xla_options's compiler options against XLA's defaults.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import prng
from riskmarl.algos import Config, Trainer
from riskmarl.algos import maddpg
from riskmarl.algos.networks import mlp_apply
from riskmarl.experiments.xla_options import training_compiler_options

CONFIGS = {
    "maddpg 1v1": {},
    "maddpg 2v2": {"adversaries": 2, "good": 2},
    "rc-demo 1v1": {"algo": "rc-maddpg", "delta": (0.01,), "method": "choice"},
}


@contextlib.contextmanager
def jax_random_streams():
    """prng's functions replaced by jax.random's."""
    saved = {name: getattr(prng, name) for name in ("split", "fold_in", "randint", "uniform_range", "bernoulli",
                                                    "gumbel", "normal")}
    prng.split = lambda key, n=2: jax.random.split(key, n)
    prng.fold_in = jax.random.fold_in
    prng.randint = lambda key, shape, maxval: jax.random.randint(key, shape, 0, maxval)
    prng.uniform_range = lambda key, shape, dtype, lo=0.0, hi=1.0: jax.random.uniform(key, shape, dtype, lo, hi)
    prng.bernoulli = lambda key, dtype: jax.random.bernoulli(key)
    prng.gumbel = lambda key, shape, dtype: jax.random.gumbel(key, shape, dtype)
    prng.normal = lambda key, shape, dtype: jax.random.normal(key, shape, dtype)
    try:
        yield
    finally:
        for name, f in saved.items():
            setattr(prng, name, f)


@contextlib.contextmanager
def whole_critic_at_own_action():
    """Trainer.own_action_values as the whole critic on the input with the own action replaced."""
    saved = maddpg.Trainer.own_action_values

    def whole(self, critics, x, actions, own):
        rows = sum(self.env.obs_dims)
        out = []
        for i, critic in enumerate(critics):
            start = rows + self.action_dim * i
            xi = jnp.concatenate([jnp.broadcast_to(x[..., :start], own.shape[:-2] + (start,)), own[..., i, :],
                                  jnp.broadcast_to(x[..., start + self.action_dim:],
                                                   own.shape[:-2] + (x.shape[-1] - start - self.action_dim,))], -1)
            out.append(mlp_apply(critic, xi)[..., 0])
        return jnp.stack(out)

    maddpg.Trainer.own_action_values = whole
    try:
        yield
    finally:
        maddpg.Trainer.own_action_values = saved


SPEEDUPS = {"threefry": jax_random_streams, "own-action-split": whole_critic_at_own_action, "xla-options": None}


def program(cfg: Config, options: dict, rounds: int):
    tr = Trainer(cfg)
    runs = jax.jit(jax.vmap(tr.init))(jnp.arange(cfg.seeds))
    step = jax.jit(tr.train_chunk, static_argnums=2, donate_argnums=0, compiler_options=options)
    frame = jnp.int32(0)
    runs, frame, _ = step(runs, frame, cfg.warmup // cfg.train_every + 1)  # past warm-up
    runs, frame, _ = step(runs, frame, rounds)  # compiles the timed length
    jax.block_until_ready(runs)
    state = {"runs": runs, "frame": frame}

    def timed() -> float:
        best = float("inf")
        for _ in range(5):
            t = time.perf_counter()
            state["runs"], state["frame"], _ = step(state["runs"], state["frame"], rounds)
            jax.block_until_ready(state["runs"])
            best = min(best, (time.perf_counter() - t) / rounds)
        return best

    return timed


def compare(cfg: Config, speedup: str, rounds: int, pairs: int) -> dict:
    options = training_compiler_options()
    on = program(cfg, options, rounds)
    if speedup == "xla-options":
        off = program(cfg, {}, rounds)
    else:
        with SPEEDUPS[speedup]():
            off = program(cfg, options, rounds)
    times = [(on(), off()) for _ in range(pairs)]
    ratios = [b / a for a, b in times]
    return {"ms_on": 1e3 * float(np.median([a for a, _ in times])), "ms_off": 1e3 * float(np.median([b for _, b in times])),
            "off_over_on": float(np.median(ratios)), "range": [float(min(ratios)), float(max(ratios))]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--rounds", type=int, default=10, help="rounds per timed run")
    p.add_argument("--pairs", type=int, default=5, help="alternating on/off timings")
    p.add_argument("--json", help="also write the results to this JSON file")
    a = p.parse_args()
    results = []
    for name, extra in CONFIGS.items():
        cfg = Config(seeds=a.seeds, buffer_size=100_000, warmup=1024, **extra)
        for speedup in SPEEDUPS:
            r = {"config": name, "seeds": a.seeds, "speedup": speedup, **compare(cfg, speedup, a.rounds, a.pairs)}
            results.append(r)
            print(f"{name:>12} seeds={a.seeds} {speedup:>16}: on {r['ms_on']:7.2f} ms/round, off {r['ms_off']:7.2f}; "
                  f"off/on {r['off_over_on']:.3f} ({r['range'][0]:.3f}-{r['range'][1]:.3f})", flush=True)
    print(f"\njax {jax.__version__} ({jax.default_backend()})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
