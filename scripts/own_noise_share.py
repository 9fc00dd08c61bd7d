"""How much of each agent's vor its own action noise causes: vor with every agent sampling,
then with one agent at a time acting greedily (argmax) while the others sample.

    python scripts/own_noise_share.py RUN_DIR [--start-states 200] [--rollouts 32]

RUN_DIR is a ``riskmarl train`` directory. Prints, per seed-averaged row, the vor of every
agent (discounted 25-step return, docs/algorithm.md, "Metrics") under each choice of greedy agent.
Keep-Away is deterministic given the joint action, so with every agent greedy vor is 0.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from riskmarl.experiments.run import load_run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--start-states", type=int, default=200)
    p.add_argument("--rollouts", type=int, default=32)
    p.add_argument("--seed", type=int, default=3)
    a = p.parse_args()
    trainer, runs, _ = load_run(a.run_dir)
    names, A = trainer.env.agent_names, trainer.cfg.n_agents
    print("greedy agent      " + "  ".join(f"{n:>12}" for n in names))
    for greedy in [None] + list(range(A)):
        modes = tuple("argmax" if i == greedy else "sample" for i in range(A))
        f = jax.jit(lambda act: trainer.rollout_start_state_variance(act, jax.random.PRNGKey(a.seed), a.start_states,
                                                                     a.rollouts, modes))
        per_seed = [np.asarray(f(jax.tree_util.tree_map(lambda x: x[s], runs.actors))) for s in range(trainer.cfg.seeds)]
        label = "none" if greedy is None else names[greedy]
        print(f"{label:<17} " + "  ".join(f"{v:>12.4f}" for v in np.mean(per_seed, axis=0)))


if __name__ == "__main__":
    main()
