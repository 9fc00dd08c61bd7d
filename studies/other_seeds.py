"""Train a finished run again at other seeds: its config.json (the same deltas and every
other setting) from seed FIRST_SEED on, then ``riskmarl evaluate`` with its defaults, so the
new seeds compare with the run's own eval.json. The held-out check of a method that was
chosen on the seeds of RUN_DIR (docs/results.md).

    python studies/other_seeds.py RUN_DIR FIRST_SEED OUT
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from riskmarl.cli import evaluate
from riskmarl.experiments.run import read_run_config, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("first_seed", type=int)
    ap.add_argument("out", type=Path)
    args = ap.parse_args()
    cfg, run = read_run_config(args.run_dir)
    train(dataclasses.replace(cfg, seed=args.first_seed).validate(), args.out, chunk_episodes=run["chunk_episodes"])
    evaluate(args.out)


if __name__ == "__main__":
    main()
