"""BenchMARL's MADDPG on VMAS ``simple_push`` at the paper's cadence: frames/s after a warm-up.

Run by ``benchmarks/peers.py`` with the peers' Python (``benchmarks/requirements-peers.txt``),
never imported by riskmarl. Prints one JSON line.

The paper's cadence, as BenchMARL's config expresses it: one vectorised VMAS env
(``off_policy_n_envs_per_worker=1``, ``--envs``) collecting 100 frames per iteration
(``off_policy_collected_frames_per_batch=100``), then one optimiser step per agent group
(``off_policy_n_optimizer_steps=1``) on a batch of 1024 (``off_policy_train_batch_size``),
replay of 1e6 frames, two hidden layers of 64 (ReLU), gamma 0.95, lr 1e-2, soft target
updates with tau 0.01, episodes of 25 steps; no evaluation, logging or checkpoints.
Differences that BenchMARL's MADDPG does not let us remove (docs/performance.md):
continuous actions with additive Gaussian exploration (it has no discrete/Gumbel-softmax
MADDPG), Adam with eps 1e-6, gradient-norm clipping off, and each group its own actor and
critic (VMAS groups ``adversary`` and ``agent`` are separate, as in MADDPG).

    python benchmarks/peer_benchmarl.py --frames 20000 --warmup-frames 2000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time


def _clock():
    """A BenchMARL callback that records the time of each iteration's collected batch: the
    interval between two is one whole iteration (100 frames collected + one update of every
    group). Defined at module level: BenchMARL pickles its callbacks."""
    from benchmarl.experiment.callback import Callback

    global Clock

    class Clock(Callback):
        def __init__(self):
            super().__init__()
            self.times = []
            self.trained = []

        def on_batch_collected(self, batch):
            self.times.append(time.perf_counter())

        def on_train_end(self, training_td, group):
            self.trained.append(time.perf_counter())

    Clock.__qualname__ = "Clock"
    return Clock()


def measure(frames: int, warmup_frames: int, envs: int = 1, threads: int | None = None, seed: int = 0) -> dict:
    import torch

    if threads:
        torch.set_num_threads(threads)
    from benchmarl.algorithms import MaddpgConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    per_iter = 100
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.share_policy_params = False
    cfg.prefer_continuous_actions = True
    cfg.gamma = 0.95
    cfg.lr = 1e-2
    cfg.clip_grad_val = None
    cfg.clip_grad_norm = False
    cfg.soft_target_update = True
    cfg.polyak_tau = 0.01
    cfg.max_n_iters = None
    cfg.max_n_frames = frames
    cfg.off_policy_collected_frames_per_batch = per_iter
    cfg.off_policy_n_envs_per_worker = envs
    cfg.off_policy_n_optimizer_steps = 1
    cfg.off_policy_train_batch_size = 1024
    cfg.off_policy_memory_size = 1_000_000
    cfg.off_policy_init_random_frames = 0
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = []
    cfg.create_json = False
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = False
    cfg.save_folder = tempfile.mkdtemp(prefix="benchmarl-")

    task = VmasTask.SIMPLE_PUSH.get_from_yaml()
    task.config["max_steps"] = 25
    algo = MaddpgConfig.get_from_yaml()
    model = MlpConfig.get_from_yaml()
    model.num_cells = [64, 64]
    model.activation_class = torch.nn.ReLU
    critic = MlpConfig.get_from_yaml()
    critic.num_cells = [64, 64]
    critic.activation_class = torch.nn.ReLU

    clock = _clock()
    exp = Experiment(task=task, algorithm_config=algo, model_config=model, critic_model_config=critic,
                     seed=seed, config=cfg, callbacks=[clock])
    groups = {g: len(a) for g, a in exp.group_map.items()}
    start = time.perf_counter()
    exp.run()
    total_s = time.perf_counter() - start
    skip = max(1, warmup_frames // per_iter)
    t = clock.times[skip:]
    if len(t) < 2:
        raise SystemExit(f"too few iterations after the warm-up: {len(clock.times)} in all, {skip} skipped")
    timed_frames = per_iter * (len(t) - 1)
    # the last group's update ends each iteration's training; the rest of it is collection
    ends = clock.trained[len(groups) - 1::len(groups)][skip:len(clock.times) - 1]
    train_s = sum(e - b for b, e in zip(t, ends))
    import benchmarl
    import torchrl
    import vmas

    return {"peer": "benchmarl", "algo": "maddpg", "task": "vmas simple_push (1 adversary, 1 good)",
            "groups": groups, "envs": envs, "frames": frames, "warmup_frames": skip * per_iter, "timed_frames": timed_frames,
            "frames_per_s": timed_frames / (t[-1] - t[0]), "total_s": total_s,
            "training_share": train_s / (t[-1] - t[0]),
            "torch_threads": torch.get_num_threads(),
            "versions": {"benchmarl": benchmarl.__version__, "torchrl": torchrl.__version__,
                         "torch": torch.__version__, "vmas": vmas.__version__}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=20_000)
    p.add_argument("--warmup-frames", type=int, default=2_000)
    p.add_argument("--threads", type=int, help="torch's intra-op threads (default: torch's own choice)")
    p.add_argument("--envs", type=int, default=1,
                   help="vectorised VMAS envs the 100 frames of an iteration come from (1: 100 steps of one env)")
    a = p.parse_args()
    result = measure(a.frames, a.warmup_frames, a.envs, a.threads)
    sys.stdout.flush()
    print(json.dumps(result))


if __name__ == "__main__":
    os.environ.setdefault("WANDB_MODE", "disabled")
    main()
