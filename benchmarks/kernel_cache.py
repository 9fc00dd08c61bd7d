"""How much a layer's kernels slow down when their input is not in cache, and how much memory an
update works in: why a round costs more than its FLOP floor (README, Performance).

The FLOP floor of ``train_throughput.py`` times every product as a call of its own, the same
inputs each time, so they stay in cache. In the training program a layer reads what the layer
before it wrote a while earlier, among the update's other arrays. This measures a 64 -> 64
layer (1024 rows a seed, the native kernels of ``riskmarl.kernels``, ReLU on the input) with its
input cycled through a set of equally sized arrays, so that each call reads an input last
touched one set ago, for sets of increasing total size; and the update's working memory, the
temporary buffers XLA allocates for one update of every agent.

    python benchmarks/kernel_cache.py
"""

from __future__ import annotations

import argparse
import time

CONFIGS = ((1, 1), (2, 2))


def layer_times(seeds: int, arrays: int, reps: int = 24) -> tuple[float, float]:
    """Microseconds per forward and per backward call (dx, dw, db) of the 64 -> 64 layer of
    ``seeds`` seeds, its input taken in turn from ``arrays`` arrays (the fastest of 5 runs)."""
    import jax
    import jax.numpy as jnp

    from riskmarl import kernels

    xs = jax.random.normal(jax.random.PRNGKey(0), (arrays, seeds, 1024, 64))
    w = jax.random.normal(jax.random.PRNGKey(1), (seeds, 64, 64)) * 0.1
    b = jnp.zeros((seeds, 64))
    g = jax.random.normal(jax.random.PRNGKey(2), (seeds, 1024, 64))
    forward = jax.vmap(lambda x, w, b: kernels.forward(x, w, b, True))
    backward = jax.vmap(lambda x, w, g: kernels.backward(x, w, g, True, True, True))

    def forward_step(i, c):
        x = jax.lax.dynamic_index_in_dim(c[0], i % arrays, keepdims=False)
        return c[0], c[1] + forward(x, w + c[1] * 1e-9, b)[0, 0, 0]

    def backward_step(i, c):
        x = jax.lax.dynamic_index_in_dim(c[0], i % arrays, keepdims=False)
        dx, dw, _ = backward(x, w + c[1] * 1e-9, g)
        return c[0], c[1] + dx[0, 0, 0] + dw[0, 0, 0]

    out = []
    for step in (forward_step, backward_step):
        f = jax.jit(lambda c, step=step: jax.lax.fori_loop(0, reps, step, c))
        jax.block_until_ready(f((xs, jnp.float32(0))))
        best = float("inf")
        for _ in range(5):
            t = time.perf_counter()
            jax.block_until_ready(f((xs, jnp.float32(0))))
            best = min(best, (time.perf_counter() - t) / reps)
        out.append(best * 1e6)
    return out[0], out[1]


def update_working_set(adversaries: int, good: int, seeds: int) -> float:
    """MiB of temporary buffers XLA allocates for one update of every agent of every seed."""
    import jax
    import jax.numpy as jnp

    from riskmarl.maddpg import Config, Trainer
    from riskmarl.xla_options import training_compiler_options

    tr = Trainer(Config(adversaries=adversaries, good=good, seeds=seeds, buffer_size=2048, warmup=1024))
    runs = jax.eval_shape(jax.vmap(tr.init), jnp.arange(seeds))
    update = jax.jit(lambda r: jax.vmap(tr.update)(r)[0], compiler_options=training_compiler_options())
    return update.lower(runs).compile().memory_analysis().temp_size_in_bytes / 2**20


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[8, 30], help="seed counts of the layer timings")
    a = p.parse_args()
    from riskmarl import kernels

    if not kernels.available():
        print("the native kernels do not run here (riskmarl.kernels): no layer timings")
        a.seeds = []
    for seeds in a.seeds:
        size = seeds * 1024 * 64 * 4 / 2**20
        print(f"64 -> 64 layer, {seeds} seeds x 1024 rows (input {size:.1f} MiB), native kernels:")
        base = None
        for arrays in (1, 2, 4, 8, 16):
            fwd, bwd = layer_times(seeds, arrays)
            base = base or (fwd, bwd)
            print(f"  inputs cycled through {arrays * size:6.1f} MiB: forward {fwd:7.0f} us ({fwd / base[0]:.2f}x)  "
                  f"backward {bwd:7.0f} us ({bwd / base[1]:.2f}x)")
    print("working memory of one update (XLA's temporary buffers):")
    for n, m in CONFIGS:
        for seeds in (1, 8, 30):
            print(f"  MADDPG {n}v{m}, {seeds:2d} seeds: {update_working_set(n, m, seeds):6.1f} MiB")


if __name__ == "__main__":
    main()
