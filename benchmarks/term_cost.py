"""The update round's cost with each actor term, side by side in one run (docs/performance.md,
"The risk terms' cost").

MADDPG, the choice method (the current default), the noise method (no term: the multiplier
steers each agent's own noise) and the choice method with the rollout terms ``pathwise``
and ``likelihood`` in its place at each of --budgets (start states x
rollouts per update): ms per round (100 frames collected + one update of every agent) at
the reference cadence, each the median over --repeats timings taken in turn across the
configurations (contention comes in bursts), each timing the fastest of 3 runs of --rounds
rounds; and the ratio to MADDPG's.

    python benchmarks/term_cost.py [--scenarios 1,1 2,2] [--seeds 8] [--budgets [16x8 64x8 ...]]
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.algos import Config, Trainer
from riskmarl.experiments.xla_options import training_compiler_options


def program(adversaries: int, good: int, seeds: int, **fields):
    """A warmed-up ``train_chunk`` of this configuration, as a function of the round count."""
    cfg = Config(adversaries=adversaries, good=good, seeds=seeds, buffer_size=100_000, warmup=1024, **fields)
    tr = Trainer(cfg)
    state = {"runs": jax.jit(jax.vmap(tr.init))(jnp.arange(seeds)), "frame": jnp.int32(0)}
    step = jax.jit(tr.train_chunk, static_argnums=2, donate_argnums=0, compiler_options=training_compiler_options())

    def run(rounds: int) -> float:
        t = time.perf_counter()
        state["runs"], state["frame"], _ = step(state["runs"], state["frame"], rounds)
        jax.block_until_ready(state["runs"])
        return time.perf_counter() - t

    run(11)  # past the warm-up: every later round updates
    return run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenarios", nargs="+", default=["1,1", "2,2"])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--budgets", nargs="*", default=["16x8"],
                   help="START_STATESxROLLOUTS of the rollout terms (none: MADDPG, choice and noise alone)")
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    rc = {"algo": "rc-maddpg", "delta": (0.01,)}
    print(f"{jax.default_backend()}, {platform.machine()}, jax {jax.__version__}; {a.seeds} seeds, "
          f"median of {a.repeats} (best of 3 x {a.rounds} rounds)")
    print(f"{'scenario':<9}{'variant':<24}{'ms/round':>10}{'x MADDPG':>10}")
    for scenario in a.scenarios:
        n, m = map(int, scenario.split(","))
        variants = {"maddpg": {}, "choice": dict(rc), "noise": dict(rc, method="noise")}
        for budget in a.budgets:
            s, k = map(int, budget.split("x"))
            for term in ("pathwise", "likelihood"):
                variants[f"{term} {budget}"] = dict(rc, actor_variance=term, term_states=s, term_rollouts=k)
        programs = {name: program(n, m, a.seeds, **fields) for name, fields in variants.items()}
        for run in programs.values():
            run(a.rounds)  # compiles the timed length
        times = {name: [] for name in programs}
        for _ in range(a.repeats):
            for name, run in programs.items():
                times[name].append(min(run(a.rounds) for _ in range(3)) / a.rounds)
        base = np.median(times["maddpg"])
        for name, t in times.items():
            print(f"{n}v{m:<7}{name:<24}{np.median(t) * 1e3:>10.1f}{np.median(t) / base:>10.2f}", flush=True)


if __name__ == "__main__":
    main()
