"""Compare evaluated runs side by side: vor, the critics' estimate, team returns, the constraint.

    python scripts/compare_runs.py runs/maddpg_1v1 runs/rc_target_1v1 runs/rc_actor_1v1

Reads each run's eval.json (``riskmarl evaluate``) and prints a Markdown table: per
agent vor and vor_critic with 95% CIs, the relative error of vor_critic against the
Monte-Carlo quantity it estimates, the team returns, and per seed whether vor <= delta.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _fmt(entry) -> str:
    if entry is None:
        return "-"
    lo, hi = entry["ci95"]
    return f"{entry['mean']:.4f} [{lo:.4f}, {hi:.4f}]"


def rows(run: Path) -> list[str]:
    s = json.loads((run / "eval.json").read_text())
    cfg = json.loads((run / "config.json").read_text())["config"]
    label = run.name
    if cfg["algo"] == "rc-maddpg":
        parts = [cfg["constraint"], cfg.get("variance_critic", "second-moment"), cfg.get("actor_variance", "action"),
                 cfg.get("variance_estimate", "critic"), cfg.get("multiplier", "gradient"), f"b={cfg['lr_lambda']:g}"]
        label += f" ({', '.join(parts)})"
    mc = s["mean_ci"]
    teams = {t: _fmt(e) for t, e in zip(s["teams"], mc["return_mean"]["teams"])}
    out = []
    for i, agent in enumerate(s["agents"]):
        critic = mc.get("vor_critic", {}).get("agents", [None] * len(s["agents"]))[i] if "vor_critic" in mc else None
        compare = s.get("vor_critic_compare_with", "vor")
        rel = "-"
        if critic is not None:
            ref = mc[compare]["agents"][i]["mean"]
            rel = f"{(critic['mean'] - ref) / ref:+.1f}x ({compare})"
        sat = "-"
        if "satisfied" in s:
            flags = [row[i] for row in s["satisfied"]]
            sat = "".join("Y" if f else "n" for f in flags) + f" ({sum(map(bool, flags))}/{len(flags)})"
        delta = f"{s['delta'][i]:.4f}" if "delta" in s else "-"
        out.append(
            f"| {label} | {cfg['episodes']} | {agent} | {_fmt(mc['vor']['agents'][i])} | "
            f"{_fmt(mc['vor_continuing']['agents'][i])} | {_fmt(critic)} | {rel} | {delta} | {sat} | "
            f"{teams['good']} | {teams['adversaries']} |"
        )
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="evaluated run directories")
    a = p.parse_args()
    print("| run | episodes | agent | vor | vor_continuing | vor_critic | critic error | delta | "
          "vor <= delta per seed | good team return | adversary team return |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in a.runs:
        for line in rows(run):
            print(line)


if __name__ == "__main__":
    main()
