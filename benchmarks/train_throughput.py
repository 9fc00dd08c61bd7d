"""Training throughput at the reference cadence (docs/performance.md).

For (1,1) and (2,2) with 1, 8 and 30 seeds: frames/s per seed and in total, the
exact matmul FLOPs of one update round (``cost_model.update_matmuls``; a test checks them
against the traced program), the GFLOP/s that achieves, the round's FLOP floor and the
matmul rate it implies, the ratio of a round's cost to that floor, and peak memory (each
configuration runs in its own process so its peak RSS is its own).

The FLOP floor is measured in the same run, alternating with the round timings: every
product of the round (forward, weight-gradient and input-gradient, of every layer of every
actor and critic, batched over the seeds) as a jitted call of its own at its own shape,
in every operand layout that forms it and compiled both ways the training program could
be (XLA's defaults and its options, ``riskmarl.experiments.xla_options``), the fastest
taken, summed. Shapes differ in rate (on a 2-core CPU a 64x5 layer's weight gradient runs
several times faster as (dy^T @ x)^T than as x^T @ dy), so one rate for all would misstate
the floor.

The machine may be shared and contention comes in bursts, so both sides are best-of
timings: a round's cost is the median of 5 timings, each the fastest of 5 runs of 10
rounds, and each timing is followed by a measurement of the floor (each product the
fastest of 3 runs); the ratio is the median of the 5 pairs' ratios. The median run's cost
and ratio are printed too.

    python benchmarks/train_throughput.py            # full table
    python benchmarks/train_throughput.py --quick    # smoke run
    python benchmarks/train_throughput.py --json out.json
    python benchmarks/train_throughput.py --variants   # also RC-MADDPG's variants, 8 seeds
    python benchmarks/train_throughput.py --jaxmarl    # JaxMARL's simple_push beside Keep-Away (1v1)

Targets on a 2-core CPU: with >= 8 seeds a round costs at most 1.3x its FLOP floor; total
frames/s at least 10x BenchMARL's MADDPG at the paper's cadence, measured side by side on
the same machine in the same run by ``benchmarks/peers.py`` (no constant from elsewhere
here); 30 seeds of (2,2) under 8 GB.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # cost_model

REPEATS = 5  # timings of a round per configuration, each followed by a measurement of the floor
CHUNKS = 5  # a timing of a round is the fastest of this many runs of rounds / CHUNKS rounds


def variant_config(name: str) -> dict:
    """Config fields of a measured algorithm: MADDPG, or RC-MADDPG: the paper's literal method
    with the constraint in the target or in the actor loss, or the demo's (the choice method)."""
    rc = {"algo": "rc-maddpg", "delta": (0.01,)}
    literal = {**rc, "method": "literal"}
    return {"maddpg": {}, "rc-target": {**literal, "constraint": "target"},
            "rc-actor": {**literal, "constraint": "actor"}, "rc-demo": {**rc, "method": "choice"}}[name]


VARIANTS = ("rc-target", "rc-actor", "rc-demo")


def matmul_floor(matmuls: list, batch: int, reps: int = 20):
    """A function that measures the FLOP floor of these (kind, rows, k, n) products (see
    ``cost_model.mlp_matmuls``), each done ``batch`` times at once as under vmap over seeds: the
    seconds they take when each is a jitted call of its own, back to back, at its own shape
    (best of 3). Each is timed in every operand layout that forms it (a weight gradient as
    x^T @ dy or as (dy^T @ x)^T), compiled both as XLA compiles by default and with the
    training program's options; the fastest counts."""
    import collections

    import jax

    from riskmarl.experiments.xla_options import training_compiler_options

    # (lhs axes, rhs axes, dimension numbers) of x @ W, x^T @ dy or dy^T @ x, and dy @ W^T
    forms = {"forward": [("rk", "kn", (((2,), (1,)), ((0,), (0,))))],
             "weight_grad": [("rk", "rn", (((1,), (1,)), ((0,), (0,)))), ("rn", "rk", (((1,), (1,)), ((0,), (0,))))],
             "input_grad": [("rn", "kn", (((2,), (2,)), ((0,), (0,))))]}
    timed = []
    for (kind, rows, k, n), count in collections.Counter(matmuls).items():
        size = {"r": rows, "k": k, "n": n}
        calls = []
        for a, b, dims in forms[kind]:
            x = jax.random.normal(jax.random.PRNGKey(0), (batch,) + tuple(size[c] for c in a))
            y = jax.random.normal(jax.random.PRNGKey(1), (batch,) + tuple(size[c] for c in b))
            for options in ({}, training_compiler_options()):
                f = jax.jit(lambda x, y, dims=dims: jax.lax.dot_general(x, y, dims), compiler_options=options)
                calls.append((f, (x, y)))
        for f, a in calls:
            jax.block_until_ready(f(*a))
        timed.append((calls, count))

    def floor() -> float:
        total = 0.0
        for calls, count in timed:
            best = float("inf")
            for _ in range(3):
                for f, args in calls:
                    t = time.perf_counter()
                    for _ in range(reps):
                        out = f(*args)
                    jax.block_until_ready(out)
                    best = min(best, time.perf_counter() - t)
            total += count * best / reps
        return total

    return floor


def measure(adversaries: int, good: int, seeds: int, rounds: int, buffer_size: int, variant: str = "maddpg",
            repeats: int = REPEATS, chunks: int = CHUNKS) -> dict:
    """Steady-state cost of update rounds (collect 100 frames + one update of every agent)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cost_model import update_flops, update_matmuls

    from riskmarl.algos import Config, Trainer
    from riskmarl.experiments.xla_options import training_compiler_options

    cfg = Config(adversaries=adversaries, good=good, seeds=seeds, buffer_size=buffer_size, warmup=1024,
                 **variant_config(variant))
    tr = Trainer(cfg)
    runs = jax.jit(jax.vmap(tr.init))(jnp.arange(seeds))
    step = jax.jit(tr.train_chunk, static_argnums=2, donate_argnums=0, compiler_options=training_compiler_options())
    frame = jnp.int32(0)
    runs, frame, _ = step(runs, frame, 11)  # fills past warm-up and compiles
    jax.block_until_ready(runs)
    chunk = max(1, rounds // chunks)
    runs, frame, _ = step(runs, frame, chunk)  # compiles the timed length
    jax.block_until_ready(runs)
    flops = update_flops(tr)
    measure_floor = matmul_floor(update_matmuls(tr), seeds)
    # The machine is shared: alternate the two measurements and keep the median of each pair's
    # ratio. Its contention comes in bursts, and the floor takes each product's fastest of three
    # short runs, so a round is timed the same way, as its fastest of CHUNKS short runs; the
    # median run is reported too.
    rounds_s, medians, floors = [], [], []
    for _ in range(repeats):
        runs_s = []
        for _ in range(chunks):
            t = time.perf_counter()
            runs, frame, _ = step(runs, frame, chunk)
            jax.block_until_ready(runs)
            runs_s.append((time.perf_counter() - t) / chunk)
        rounds_s.append(min(runs_s))
        medians.append(float(np.median(runs_s)))
        floors.append(measure_floor())
    ratios = [r / f for r, f in zip(rounds_s, floors)]
    per_round, floor = float(np.median(rounds_s)), float(np.median(floors))
    rate = flops * seeds / floor / 1e9
    fps_seed = cfg.train_every / per_round
    return {
        "scenario": f"{adversaries}v{good}", "algo": variant, "seeds": seeds, "frames_per_s_per_seed": fps_seed,
        "frames_per_s_total": fps_seed * seeds, "ms_per_round": per_round * 1e3, "floor_ms": floor * 1e3,
        "gflop_per_round_per_seed": flops / 1e9, "achieved_gflops": flops * seeds / per_round / 1e9,
        "matmul_gflops": rate, "cost_over_floor": float(np.median(ratios)),
        "cost_over_floor_range": [float(min(ratios)), float(max(ratios))],
        "ms_per_round_median_run": float(np.median(medians)) * 1e3,
        "cost_over_floor_median_run": float(np.median([m / f for m, f in zip(medians, floors)])),
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2,
    }


JAXMARL_TASK = "jaxmarl:MPE_simple_push_v3"


def compare_tasks(seeds: int, rounds: int, buffer_size: int, repeats: int = REPEATS, chunks: int = CHUNKS) -> dict:
    """MADDPG's frames/s per seed on Keep-Away 1v1 (mpe2, the same physics) and on JaxMARL's
    simple_push through ``riskmarl.envs.jaxmarl`` (1v1), the same configuration, in one process.
    The two programs take turns, a chunk of ``rounds / chunks`` rounds each, ``repeats x chunks``
    times, so that bursts of contention on a shared machine fall on both alike: frames/s are each
    program's fastest chunk, and the ratio is theirs (with the median and quartiles of the
    turn-by-turn ratios beside it)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from riskmarl.algos import Config, Trainer
    from riskmarl.experiments.xla_options import training_compiler_options

    chunk = max(1, rounds // chunks)
    programs = {}
    for task, extra in (("keepaway", {"dynamics": "mpe2"}), (JAXMARL_TASK, {})):
        tr = Trainer(Config(task=task, seeds=seeds, buffer_size=buffer_size, warmup=1024, **extra))
        step = jax.jit(tr.train_chunk, static_argnums=2, donate_argnums=0, compiler_options=training_compiler_options())
        runs, frame, _ = step(jax.jit(jax.vmap(tr.init))(jnp.arange(seeds)), jnp.int32(0), 11)  # past warm-up
        runs, frame, _ = step(runs, frame, chunk)  # compiles the timed length
        jax.block_until_ready(runs)
        programs[task] = [step, runs, frame]
    seconds = {task: [] for task in programs}
    for _ in range(repeats * chunks):
        for task, program in programs.items():
            step, runs, frame = program
            t = time.perf_counter()
            runs, frame, _ = step(runs, frame, chunk)
            jax.block_until_ready(runs)
            seconds[task].append((time.perf_counter() - t) / chunk)
            program[1:] = runs, frame
    ours, theirs = (np.asarray(seconds[t]) for t in programs)
    turns = theirs / ours  # > 1: Keep-Away faster
    train_every = Config().train_every
    return {"seeds": seeds, "keepaway_frames_per_s_per_seed": train_every / ours.min(),
            "jaxmarl_frames_per_s_per_seed": train_every / theirs.min(),
            "keepaway_over_jaxmarl": float(theirs.min() / ours.min()),
            "turns_median": float(np.median(turns)), "turns_quartiles": np.quantile(turns, [0.25, 0.75]).tolist()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small smoke run (1 and 2 seeds, few rounds)")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.add_argument("--variants", action="store_true",
                   help=f"also measure RC-MADDPG ({', '.join(VARIANTS)}) with 8 seeds")
    p.add_argument("--jaxmarl", action="store_true",
                   help=f"instead: MADDPG on {JAXMARL_TASK} beside Keep-Away 1v1 (mpe2), 1 and 8 seeds, in one run")
    p.add_argument("--one", nargs=5, type=int, metavar=("N", "M", "SEEDS", "ROUNDS", "BUFFER"), help=argparse.SUPPRESS)
    p.add_argument("--variant", default="maddpg", help=argparse.SUPPRESS)
    p.add_argument("--repeats", type=int, default=REPEATS, help=argparse.SUPPRESS)  # with --one (smoke runs)
    p.add_argument("--chunks", type=int, default=CHUNKS, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.one:
        print(json.dumps(measure(*a.one, variant=a.variant, repeats=a.repeats, chunks=a.chunks)))
        return
    seeds_list = (1, 2) if a.quick else (1, 8, 30)
    rounds = 5 if a.quick else 50
    buffer = 20_000 if a.quick else 1_000_000
    if a.jaxmarl:
        results = [compare_tasks(s, rounds, buffer, *((2, 2) if a.quick else ())) for s in seeds_list[:2]]
        for x in results:
            print(f"MADDPG 1v1 seeds={x['seeds']}: Keep-Away {x['keepaway_frames_per_s_per_seed']:,.0f} frames/s/seed, "
                  f"{JAXMARL_TASK} {x['jaxmarl_frames_per_s_per_seed']:,.0f}: Keep-Away {x['keepaway_over_jaxmarl']:.2f}x "
                  f"as fast (turn by turn: median {x['turns_median']:.2f}, quartiles "
                  f"{x['turns_quartiles'][0]:.2f}-{x['turns_quartiles'][1]:.2f})", flush=True)
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"jaxmarl": results}, f, indent=2)
        return
    runs = [("maddpg", n, m, s) for n, m in ((1, 1), (2, 2)) for s in seeds_list]
    if a.variants:
        runs += [(v, n, m, seeds_list[-1] if a.quick else 8) for v in VARIANTS for n, m in ((1, 1), (2, 2))]
    results = []
    for variant, n, m, s in runs:
        r = subprocess.run([sys.executable, __file__, "--one", str(n), str(m), str(s), str(rounds), str(buffer),
                            "--variant", variant], capture_output=True, text=True, check=True)
        results.append(json.loads(r.stdout.strip().splitlines()[-1]))
        x = results[-1]
        print(f"{x['algo']:>9} {x['scenario']} seeds={x['seeds']:>2}: {x['frames_per_s_per_seed']:>8,.0f} frames/s/seed "
              f"{x['frames_per_s_total']:>8,.0f} total  {x['ms_per_round']:7.2f} ms/round (floor {x['floor_ms']:.2f})  "
              f"{x['gflop_per_round_per_seed']:.3f} GFLOP/round/seed  achieved {x['achieved_gflops']:5.1f} GFLOP/s  "
              f"matmul {x['matmul_gflops']:5.1f} GFLOP/s  cost/floor {x['cost_over_floor']:.2f} "
              f"({x['cost_over_floor_range'][0]:.2f}-{x['cost_over_floor_range'][1]:.2f}; median run "
              f"{x['cost_over_floor_median_run']:.2f})  "
              f"peak {x['peak_rss_gb']:.2f} GB", flush=True)
    import jax

    print(f"\nmachine: {platform.machine()} {platform.processor() or ''}, {__import__('os').cpu_count()} CPUs, "
          f"jax {jax.__version__} ({jax.default_backend()}); buffer {buffer:,} transitions per seed")
    for x in results:
        print(f"{x['algo']:>9} {x['scenario']} seeds={x['seeds']:>2}: {x['frames_per_s_total']:,.0f} frames/s "
              f"total; round cost {x['cost_over_floor']:.2f}x its FLOP floor")
    print("against BenchMARL and JaxMARL on this machine in one run: benchmarks/peers.py")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"results": results, "jax": jax.__version__, "cpus": __import__("os").cpu_count()}, f, indent=2)


if __name__ == "__main__":
    main()
