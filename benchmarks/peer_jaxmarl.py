"""JaxMARL's ``MPE_simple_push_v3`` environment steps/s: vmapped, jitted, random actions.

Run by ``benchmarks/peers.py`` with the peers' Python (``benchmarks/requirements-peers.txt``),
never imported by riskmarl. Measured as ``env_throughput.measure_jax`` measures riskmarl's
Keep-Away, so the two rows compare: ``env.step`` (JaxMARL's auto-reset included) vmapped over
``n_envs`` environments, ``steps_per_call`` steps per jitted ``lax.scan``, random actions drawn
inside the loop (JaxMARL's default discrete actions, 5 per agent, uniform), every observation
and reward folded into a checksum, the batch split over one XLA CPU device per core;
compile excluded, best of ``repeats`` timed calls after a warm-up. Prints one JSON line.

    python benchmarks/peer_jaxmarl.py --sizes 1 1024 --repeats 3
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__" and "jax" not in sys.modules:
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={os.cpu_count()}"
    )

import argparse
import json
import statistics
import time


def steps_per_call(n_envs: int) -> int:  # as env_throughput._default_steps_per_call
    return int(min(max(2**17 // n_envs, 100), 1000))


def measure(n_envs: int, repeats: int = 5) -> dict:
    import jax
    import jax.numpy as jnp
    import jaxmarl
    from jax.sharding import PartitionSpec

    env = jaxmarl.make("MPE_simple_push_v3")
    agents = env.agents
    n_actions = [env.action_space(a).n for a in agents]
    steps = steps_per_call(n_envs)
    devices = max(d for d in range(1, jax.local_device_count() + 1) if n_envs % d == 0)

    def batch_step(carry, _):
        key, state, checksum = carry
        n = jax.tree_util.tree_leaves(state)[0].shape[0]
        key, action_key, step_key = jax.random.split(key[0], 3)
        keys = jax.random.split(action_key, len(agents))
        actions = {a: jax.random.randint(k, (n,), 0, na) for a, k, na in zip(agents, keys, n_actions)}
        obs, state, rewards, dones, _ = jax.vmap(env.step)(jax.random.split(step_key, n), state, actions)
        checksum = (checksum + sum(o.sum() for o in obs.values()) + sum(r.sum() for r in rewards.values())
                    + dones["__all__"].sum())
        return (key[None], state, checksum), None

    def run(carry):
        return jax.lax.scan(batch_step, carry, None, steps)[0]

    mesh = jax.make_mesh((devices,), ("envs",), devices=jax.local_devices()[:devices])
    spec = PartitionSpec("envs")
    run = jax.jit(jax.shard_map(run, mesh=mesh, in_specs=spec, out_specs=spec))
    key, reset_key = jax.random.split(jax.random.PRNGKey(0))
    _, state = jax.vmap(env.reset)(jax.random.split(reset_key, n_envs))
    carry = jax.device_put((jax.random.split(key, devices), state, jnp.zeros(devices)),
                           jax.NamedSharding(mesh, spec))
    start = time.perf_counter()
    compiled = run.lower(carry).compile()
    compile_s = time.perf_counter() - start
    carry = jax.block_until_ready(compiled(carry))  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        carry = jax.block_until_ready(compiled(carry))
        times.append(time.perf_counter() - start)
    work = n_envs * steps
    return {"peer": "jaxmarl", "scenario": "MPE_simple_push_v3 (1 adversary, 1 good, discrete)", "n_envs": n_envs,
            "devices": devices, "steps_per_call": steps, "repeats": repeats,
            "steps_per_s_best": work / min(times), "steps_per_s_median": work / statistics.median(times),
            "compile_s": compile_s, "jax": jax.__version__}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 8192])
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    print(json.dumps([measure(n, a.repeats) for n in a.sizes]))


if __name__ == "__main__":
    main()
