"""Copy the results of a reproduction, or of a folder of them, without what only training needs
(checkpoints, parameters, raw returns, the compilation cache): what `riskmarl report DST`
rebuilds the tables and plots from, and what others re-analyse. Files already in DST are
replaced by SRC's, so rerunning it refreshes DST as the runs go on.

    python scripts/keep_results.py runs/paper-table results/paper
"""

from __future__ import annotations

import argparse
import fnmatch
import shutil
from pathlib import Path

from riskmarl.experiments.layout import (
    CACHE_DIR, CONFIG, DELTA_JSON, EVAL_JSON, METRICS, PROTOCOL_JSON, REACHABILITY_JSON, TABLE_CSV, TABLE_MD,
)

KEEP = (PROTOCOL_JSON, DELTA_JSON, EVAL_JSON, CONFIG, METRICS, REACHABILITY_JSON, TABLE_MD, TABLE_CSV, "*.png")


def kept(src: Path) -> list[Path]:
    """The files of ``src`` to keep, relative to it: a job's only once it is evaluated."""
    unfinished = lambda d: (d / CONFIG).exists() and not (d / EVAL_JSON).exists()  # noqa: E731
    return sorted(p.relative_to(src) for p in src.rglob("*")
                  if p.is_file() and CACHE_DIR not in p.parts and not unfinished(p.parent)
                  and any(fnmatch.fnmatch(p.name, k) for k in KEEP))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path, help="a reproduction, or a folder of them")
    ap.add_argument("dst", type=Path, help="where the results go")
    args = ap.parse_args()
    files = kept(args.src)
    if not files:
        ap.error(f"{args.src} holds no results")
    for rel in files:
        (args.dst / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(args.src / rel, args.dst / rel)
    size = sum((args.dst / rel).stat().st_size for rel in files)
    print(f"copied {len(files)} files ({size / 2**20:.1f} MiB) to {args.dst}")


if __name__ == "__main__":
    main()
