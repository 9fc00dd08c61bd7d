"""Environment steps per second: the JAX Keep-Away env against mpe2's ``simple_push_v3``.

JAX: ``KeepAway.step`` (auto-reset included) vmapped over ``n_envs`` environments,
``steps_per_call`` steps per jitted ``lax.scan``, random actions drawn inside the
loop, every observation and reward folded into a checksum so that XLA cannot drop
them. Compile time is excluded; each configuration is timed ``repeats`` times and
the best run is reported (the median too). The batch is split over all XLA CPU
devices, which this script creates one per core: XLA runs these small fusions on a
single thread, so one device uses only one core.

mpe2: ``simple_push_v3.parallel_env(max_cycles=25)`` (1 adversary, 1 good agent,
its only layout) stepped with ``action_space.sample()`` actions, reset when done.

    python benchmarks/env_throughput.py [--quick] [--json PATH] [--actions uniform|gumbel]
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__" and "jax" not in sys.modules:
    # must happen before jax starts its CPU backend
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={os.cpu_count()}"
    )

import argparse
import json
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from riskmarl.envs.keepaway import KeepAway


def _default_steps_per_call(n_envs: int) -> int:
    # enough work per call that the loop overhead stays small, without long calls at 8192 envs
    return int(np.clip(2**17 // n_envs, 100, 1000))


def measure_jax(
    n_adversaries: int = 1,
    n_good: int = 1,
    n_envs: int = 1024,
    steps_per_call: int | None = None,
    repeats: int = 5,
    key_impl: str = "threefry2x32",
    devices: int | None = None,
    dynamics: str = "classic",
    action_form: str = "vector",
    actions: str = "uniform",
) -> dict:
    """Env-steps/s of ``KeepAway.step`` vmapped over ``n_envs`` environments.

    ``devices``: XLA devices to split the batch over (default: all that divide
    ``n_envs``). ``actions``: ``"uniform"`` samples the action space (uniform
    [0,1]^5 or uniform integers); ``"gumbel"`` draws softmax(Gumbel noise), the
    soft one-hots of MADDPG's behaviour policy (vector actions only).
    """
    env = KeepAway(n_adversaries, n_good, dynamics=dynamics, action_form=action_form)
    steps = steps_per_call or _default_steps_per_call(n_envs)
    if devices is None:
        devices = max(d for d in range(1, jax.local_device_count() + 1) if n_envs % d == 0)
    if n_envs % devices:
        raise ValueError(f"n_envs={n_envs} is not divisible by devices={devices}")

    def random_actions(key, n):
        # drawn flat, then reshaped: on CPU, JAX's threefry is a rolled loop whose
        # unfused passes cost 2-3x more on arrays with tiny minor axes like (n, A, 5)
        shape = (n,) + env.action_shape
        size = int(np.prod(shape))
        if env.action_form == "discrete":
            return jax.random.randint(key, (size,), 0, 5).reshape(shape)
        if actions == "gumbel":
            return jax.nn.softmax(jax.random.gumbel(key, (size,)).reshape(shape), axis=-1)
        return jax.random.uniform(key, (size,)).reshape(shape)

    def batch_step(carry, _):
        # one key per device, as a trainer holding one key would: split into the
        # step's action key and per-env reset keys
        key, state, checksum = carry  # key and checksum: one per device
        n = state.t.shape[0]
        key, action_key, reset_key = jax.random.split(key[0], 3)
        step = jax.vmap(env.step)
        obs, state, rewards, done, _ = step(jax.random.split(reset_key, n), state, random_actions(action_key, n))
        checksum = checksum + sum(o.sum() for o in obs) + rewards.sum() + done.sum()
        return (key[None], state, checksum), None

    def run(carry):  # on each device: its share of the envs, `steps` steps
        return jax.lax.scan(batch_step, carry, None, steps)[0]

    mesh = jax.make_mesh((devices,), ("envs",), devices=jax.local_devices()[:devices])
    spec = PartitionSpec("envs")
    run = jax.jit(jax.shard_map(run, mesh=mesh, in_specs=spec, out_specs=spec))

    key, state_key = jax.random.split(jax.random.key(0, impl=key_impl))
    state = jax.vmap(env.reset_state)(jax.random.split(state_key, n_envs))
    carry = (jax.random.split(key, devices), state, jnp.zeros(devices))
    carry = jax.device_put(carry, jax.NamedSharding(mesh, spec))
    start = time.perf_counter()
    compiled = run.lower(carry).compile()
    compile_s = time.perf_counter() - start
    carry = jax.block_until_ready(compiled(carry))  # warm-up
    times, cpu_times = [], []
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        carry = jax.block_until_ready(compiled(carry))
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu_start)
    if not np.isfinite(np.asarray(carry[2])).all():
        raise RuntimeError("non-finite observations or rewards")
    work = n_envs * steps
    return {
        "scenario": f"{n_adversaries}v{n_good} {dynamics}/{action_form}",
        "n_envs": n_envs,
        "devices": devices,
        "key_impl": key_impl,
        "actions": actions,
        "steps_per_call": steps,
        "repeats": repeats,
        "steps_per_s_best": work / min(times),
        "steps_per_s_median": work / statistics.median(times),
        "steps_per_cpu_s": work / min(cpu_times),
        "compile_s": compile_s,
    }


def measure_mpe2(seconds: float = 3.0, seed: int = 0) -> dict:
    """Env-steps/s of mpe2's ``simple_push_v3`` parallel env (1v1) under random actions."""
    from mpe2 import simple_push_v3

    env = simple_push_v3.parallel_env(max_cycles=25)
    env.reset(seed=seed)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed + i)
    steps = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    while (elapsed := time.perf_counter() - start) < seconds:
        env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
        if not env.agents:
            env.reset()
    cpu = time.process_time() - cpu_start
    env.close()
    return {"scenario": "1v1 mpe2 simple_push_v3", "steps": steps, "seconds": elapsed,
            "steps_per_s": steps / elapsed, "steps_per_cpu_s": steps / cpu}


def machine() -> dict:
    return {
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": jax.local_device_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),  # other work on the machine skews timings
    }


def _configs(quick: bool) -> list[dict]:
    sizes = [1, 1024] if quick else [1, 64, 1024, 8192]
    configs = [dict(n_adversaries=n, n_good=m, n_envs=s) for n, m in [(1, 1), (2, 2)] for s in sizes]
    if not quick:  # what one core gives, and the cheaper RBG key
        for n, m in [(1, 1), (2, 2)]:
            configs.append(dict(n_adversaries=n, n_good=m, n_envs=8192, devices=1))
            configs.append(dict(n_adversaries=n, n_good=m, n_envs=8192, key_impl="rbg"))
    return configs


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions and configurations (smoke test)")
    parser.add_argument("--json", metavar="PATH", help="also write the results to this JSON file")
    parser.add_argument("--actions", choices=["uniform", "gumbel"], default="uniform",
                        help="random actions for the JAX env (default: uniform, like action_space.sample())")
    args = parser.parse_args(argv)

    info = machine()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()), flush=True)
    mpe2 = measure_mpe2(seconds=1.0 if args.quick else 5.0)
    rows = []
    for config in _configs(args.quick):
        rows.append(measure_jax(**config, repeats=2 if args.quick else 5, actions=args.actions))
        print(f"  {rows[-1]['scenario']}, {rows[-1]['n_envs']} envs: {rows[-1]['steps_per_s_best']:,.0f} steps/s",
              file=sys.stderr, flush=True)

    print(f"{'scenario':<24} {'n_envs':>6} {'dev':>3} {'key':>12} {'T':>5} {'steps/s best':>13} "
          f"{'median':>11} {'x mpe2':>7} {'steps/cpu-s':>12} {'x mpe2':>7}")
    print(f"{mpe2['scenario']:<24} {1:>6} {'-':>3} {'-':>12} {'-':>5} {mpe2['steps_per_s']:>13,.0f} {'':>11} "
          f"{1:>7.0f} {mpe2['steps_per_cpu_s']:>12,.0f} {1:>7.0f}")
    for r in rows:
        print(f"{r['scenario']:<24} {r['n_envs']:>6} {r['devices']:>3} {r['key_impl']:>12} {r['steps_per_call']:>5} "
              f"{r['steps_per_s_best']:>13,.0f} {r['steps_per_s_median']:>11,.0f} "
              f"{r['steps_per_s_best'] / mpe2['steps_per_s']:>7.0f} {r['steps_per_cpu_s']:>12,.0f} "
              f"{r['steps_per_cpu_s'] / mpe2['steps_per_cpu_s']:>7.0f}")
    print(f"steps/s: wall clock, best and median of {rows[0]['repeats']} timed calls after a warm-up (compile "
          f"excluded); steps/cpu-s: per second of this process's CPU time (best call), robust to other load; "
          f"actions: {args.actions}; 'x mpe2' is against mpe2's 1v1 for every scenario (it has no other)")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "mpe2": mpe2, "jax": rows}, f, indent=2)


if __name__ == "__main__":
    main()
