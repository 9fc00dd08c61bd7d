"""riskmarl side by side with its peers, on the same machine in the same run.

One invocation measures, one after another:

- BenchMARL's MADDPG on VMAS ``simple_push`` (1 adversary, 1 good agent: Keep-Away 1v1's
  equivalent) at the paper's cadence, frames/s after a warm-up (``peer_benchmarl.py``);
- riskmarl's MADDPG and the demo's method (RC-MADDPG, ``method="choice"``) on Keep-Away 1v1
  with 1 and 8 seeds: frames/s in total (seeds x frames / s) and a round's cost against its
  FLOP floor (``train_throughput.py --one``, each in a process of its own);
- JaxMARL's ``MPE_simple_push_v3`` environment steps/s (``peer_jaxmarl.py``) next to
  riskmarl's Keep-Away 1v1 (``env_throughput.measure_jax``) at the same batch sizes, with the
  same discrete random actions, and riskmarl's vector actions (what training feeds it) too;

then prints one table: the machine (CPU model, cores, AVX-512 or not), every measurement, and
the ratios. The peers are not dependencies of riskmarl: they live in a venv of their own
(``benchmarks/requirements-peers.txt``, docs/performance.md), named with ``--peers-python``
(or ``PEERS_PYTHON``); without one, a peer importable by this Python is used. A peer that is
not installed is reported as "not installed", never replaced by a figure from elsewhere.

    python benchmarks/peers.py --peers-python /work/peers-venv/bin/python        # full (~11 min)
    python benchmarks/peers.py --tiny                                            # smoke run
    python benchmarks/peers.py --json out.json ...
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
NOT_INSTALLED = "not installed"


def machine() -> dict:
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model in ("", platform.machine(), platform.processor()):
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "avx512": "avx512f" in flags if flags else None,
            "python": platform.python_version(), "load_average_1min": round(os.getloadavg()[0], 2)}


def _run_json(cmd: list, timeout: float, env: dict | None = None):
    """The last stdout line of ``cmd`` as JSON, or an error string (its stderr's tail)."""
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=HERE.parent)
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout:.0f} s"
    if r.returncode:
        return "failed: " + (r.stderr.strip().splitlines() or ["?"])[-1][:200]
    return json.loads(r.stdout.strip().splitlines()[-1])


def peer_python(requested: str | None, module: str) -> str | None:
    """A Python that imports ``module``: the requested one, else this one; None if neither."""
    for python in [requested, sys.executable]:
        if python and Path(python).exists():
            probe = f"import importlib.util, sys; sys.exit(importlib.util.find_spec({module!r}) is None)"
            if subprocess.run([python, "-c", probe], capture_output=True).returncode == 0:
                return python
    return None


def _ours_env(sizes: list, repeats: int) -> list:
    """riskmarl's Keep-Away 1v1 env-steps/s, as ``env_throughput.py`` measures it, in a process
    of its own (one XLA CPU device per core must be set before jax starts)."""
    code = ("import json, sys; sys.path.insert(0, 'benchmarks'); import env_throughput as e; "
            f"print(json.dumps([e.measure_jax(1, 1, n_envs=n, repeats={repeats}, dynamics=d, action_form=f) "
            f"for n in {sizes!r} for d, f in (('mpe2', 'discrete'), ('classic', 'vector'))]))")
    env = dict(os.environ, XLA_FLAGS=os.environ.get("XLA_FLAGS", "")
               + f" --xla_force_host_platform_device_count={os.cpu_count()}")
    return _run_json([sys.executable, "-c", code], timeout=900, env=env)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--peers-python", default=os.environ.get("PEERS_PYTHON") or None,
                   help="a Python with benchmarl/vmas and jaxmarl installed (default: $PEERS_PYTHON, else this one)")
    p.add_argument("--tiny", action="store_true", help="seconds-long smoke run: tiny sizes, numbers meaningless")
    p.add_argument("--benchmarl-frames", type=int,
                   help="frames BenchMARL trains for, per run (default 5,000, the first 1,000 untimed; tiny 400)")
    p.add_argument("--benchmarl-envs", type=int, nargs="+",
                   help="VMAS env counts BenchMARL collects its 100 frames from, one run each (default 1 and 100: "
                        "100 sequential frames of one env, as riskmarl collects a seed's round, and one step of "
                        "100 vectorised envs; tiny 1)")
    p.add_argument("--seeds", type=int, nargs="+", help="riskmarl's seeds (default 1 8; tiny 1)")
    p.add_argument("--methods", nargs="+", choices=("maddpg", "rc-demo"), default=("maddpg", "rc-demo"),
                   help="riskmarl's methods (default both: MADDPG and the demo's RC-MADDPG)")
    p.add_argument("--env-sizes", type=int, nargs="+", help="env batch sizes (default 1 64 1024 8192; tiny 1)")
    p.add_argument("--benchmarl-threads", type=int, nargs="+",
                   help="torch thread counts BenchMARL runs with, one run each; the fastest is the yardstick "
                        f"(default 1 and {os.cpu_count()}: on a loaded machine torch's OpenMP threads can "
                        "spin-wait many-fold slower than one thread)")
    p.add_argument("--json", help="also write the results to this JSON file")
    a = p.parse_args(argv)

    tiny = a.tiny
    seeds = a.seeds or ((1,) if tiny else (1, 8))
    rounds, buffer = (11, 2_000) if tiny else (50, 1_000_000)  # tiny: 11 rounds, the warm-up's compiled length
    timing = ["--repeats", "1", "--chunks", "1"] if tiny else []
    sizes = a.env_sizes or ([1] if tiny else [1, 64, 1024, 8192])
    repeats = 2 if tiny else 5
    bm_frames = a.benchmarl_frames or (400 if tiny else 5_000)
    bm_threads = a.benchmarl_threads or ([1] if tiny else sorted({1, os.cpu_count() or 1}))
    bm_warmup = 100 if tiny else 1_000
    bm_envs = a.benchmarl_envs or ([1] if tiny else [1, 100])
    info = machine()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()), flush=True)

    results = {"machine": info, "tiny": tiny}
    py = peer_python(a.peers_python, "benchmarl")
    if py is None:
        results["benchmarl"] = NOT_INSTALLED
    else:
        runs = []
        for envs in bm_envs:
            for threads in bm_threads:
                print(f"BenchMARL MADDPG, {bm_frames:,} frames, {envs} env(s), {threads} torch thread(s) ...",
                      file=sys.stderr, flush=True)
                runs.append(_run_json([py, str(HERE / "peer_benchmarl.py"), "--frames", str(bm_frames),
                                       "--warmup-frames", str(bm_warmup), "--envs", str(envs), "--threads", str(threads)],
                                      timeout=1200, env=dict(os.environ, WANDB_MODE="disabled")))
        done = [x for x in runs if isinstance(x, dict)]
        results["benchmarl_runs"] = runs
        results["benchmarl"] = max(done, key=lambda x: x["frames_per_s"]) if done else runs[0]
    ours = []
    for variant in a.methods:
        for s in seeds:
            print(f"riskmarl {variant}, {s} seeds ...", file=sys.stderr, flush=True)
            ours.append(_run_json([sys.executable, str(HERE / "train_throughput.py"), "--one", "1", "1", str(s),
                                   str(rounds), str(buffer), "--variant", variant, *timing], timeout=900))
    results["riskmarl_train"] = ours
    py = peer_python(a.peers_python, "jaxmarl")
    if py is None:
        results["jaxmarl"] = NOT_INSTALLED
    else:
        print("JaxMARL env steps ...", file=sys.stderr, flush=True)
        results["jaxmarl"] = _run_json([py, str(HERE / "peer_jaxmarl.py"), "--sizes", *map(str, sizes),
                                        "--repeats", str(repeats)], timeout=900)
    print("riskmarl env steps ...", file=sys.stderr, flush=True)
    results["riskmarl_env"] = _ours_env(sizes, repeats)
    print_table(results)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=2)


def _fmt(x) -> str:
    return f"{x:,.0f}" if isinstance(x, (int, float)) else str(x)


def print_table(r: dict) -> None:
    m = r["machine"]
    avx = {True: "AVX-512", False: "no AVX-512", None: "AVX-512 unknown"}[m["avx512"]]
    print(f"\n## Side by side{' (tiny smoke run: numbers meaningless)' if r['tiny'] else ''}\n")
    print(f"machine: {m['cpu']}, {m['cores']} cores, {avx}; load average {m['load_average_1min']} at the start\n")
    bm = r["benchmarl"]
    bm_fps = bm["frames_per_s"] if isinstance(bm, dict) else None
    desc = "BenchMARL MADDPG, VMAS simple_push"
    print("| training (1v1, 100 frames + one update per round, batch 1024) | seeds | frames/s total "
          "| x BenchMARL | cost/floor |")
    print("|---|---:|---:|---:|---:|")
    for x in r.get("benchmarl_runs") or [bm]:
        if isinstance(x, dict):
            mark = " (the yardstick: fastest)" if x is bm or x == bm else ""
            print(f"| BenchMARL {x['versions']['benchmarl']} MADDPG, VMAS simple_push, {x['envs']} env(s), "
                  f"{x['torch_threads']} torch thread(s), {x['timed_frames']:,} frames timed after "
                  f"{x['warmup_frames']:,}{mark} | 1 | {x['frames_per_s']:,.0f} | "
                  f"{x['frames_per_s'] / bm_fps:.2f} | - |")
        else:
            print(f"| {desc} | 1 | {x} | - | - |")
    for x in r["riskmarl_train"]:
        if not isinstance(x, dict):
            print(f"| riskmarl | ? | {x} | - | - |")
            continue
        name = {"maddpg": "riskmarl MADDPG", "rc-demo": "riskmarl RC-MADDPG, the demo's method (choice)"}[x["algo"]]
        ratio = f"{x['frames_per_s_total'] / bm_fps:.1f}x" if bm_fps else (bm if isinstance(bm, str) else "-")
        print(f"| {name} | {x['seeds']} | {x['frames_per_s_total']:,.0f} | {ratio} | "
              f"{x['cost_over_floor']:.2f} ({x['cost_over_floor_range'][0]:.2f}-{x['cost_over_floor_range'][1]:.2f}) |")
    jm = r["jaxmarl"]
    ours = r["riskmarl_env"]
    print("\n| env steps/s (1v1, vmapped, jitted, random actions) | envs | JaxMARL MPE_simple_push_v3 "
          "| riskmarl Keep-Away, mpe2 dynamics, discrete | x JaxMARL | riskmarl Keep-Away, classic, vector |")
    print("|---|---:|---:|---:|---:|---:|")
    if not isinstance(ours, list):
        print(f"| riskmarl env: {ours} | | | | | |")
        return
    by = {(o["n_envs"], o["scenario"].split("/")[-1]): o for o in ours}  # discrete: mpe2 dynamics
    for n in sorted({o["n_envs"] for o in ours}):
        peer = next((j for j in jm if j["n_envs"] == n), None) if isinstance(jm, list) else None
        d, v = by[(n, "discrete")]["steps_per_s_best"], by[(n, "vector")]["steps_per_s_best"]
        pj = peer["steps_per_s_best"] if peer else None
        print(f"| best of {ours[0]['repeats']} calls | {n:,} | {_fmt(pj if pj else jm)} | {d:,.0f} | "
              f"{f'{d / pj:.1f}x' if pj else (jm if isinstance(jm, str) else '-')} | {v:,.0f} |")
    print("\nratios are within this run; a peer that is not installed is reported so, never replaced by a "
          "figure from elsewhere")


if __name__ == "__main__":
    main()
