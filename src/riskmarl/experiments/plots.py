"""Every plot (matplotlib, file-only Agg backend): a reproduction's learning curves per scenario and
its reward against vor, a training run's learning curves, and a frontier's reward against risk
per agent. Reads the saved results through :mod:`riskmarl.experiments.layout`.

Made for a paper: titles name no absolute path and fit their panels, one legend per figure
below its panels (never on the data), each stage's curve with its own colour, line style and
markers (curves that coincide stay apart), and a symmetric-log axis with at most
``SYMLOG_TICKS`` labelled ticks, whatever the range of the values."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from riskmarl.envs import title as task_title
from riskmarl.errors import UsageError
from riskmarl.experiments.layout import (
    METRICS, PLOTS, RUN_PLOT, Stage, good_indices, jobs_with_metrics, paper_row, read_curves, read_delta,
    read_summary, scenario_name, stages,
)
from riskmarl.experiments.protocol import Protocol
from riskmarl.experiments.run import read_run_config
from riskmarl.experiments.stats import bootstrap_ci

# a method's colour, and its control's; the methods of protocols from before 0.3 by constraint mode
METHOD_COLORS = {"choice": ("tab:green", "tab:gray"), "actor": ("tab:green", "tab:gray"),
                 "literal": ("tab:orange", "tab:brown"), "target": ("tab:orange", "tab:brown"),
                 "step": ("tab:olive", "tab:gray"), "cvar": ("tab:purple", "tab:gray"), "noise": ("tab:red", "tab:gray")}


def stage_style(name: str) -> tuple[str, str]:
    """(label, colour) of a stage's folder name (``layout.Stage.name``)."""
    if name == "maddpg":
        return "MADDPG", "tab:blue"
    method, _, held = name.removeprefix("rc-maddpg-").partition("-lambda")
    main, control = METHOD_COLORS[method]
    return (f"control (lambda = {held}), {method}", control) if held else (f"RC-MADDPG {method}", main)


# each stage's line style and marker, in the order of the stages drawn: curves that lie on top
# of one another (MADDPG and the control often do) stay distinguishable
LINE_STYLES = (("-", None), ("--", "o"), (":", "s"), ("-.", "^"), ((0, (5, 1, 1, 1)), "D"))
SYMLOG_TICKS = 7


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (creating its folder) and free it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def run_curves(run_dirs: list[Path]) -> dict:
    """The learning curves of training runs (the seeds of one configuration): their metrics.csv
    (:func:`riskmarl.experiments.layout.read_curves`), the estimate's name (``measure``) and how
    it was made (``estimate``)."""
    cfgs = [read_run_config(job)[0] for job in run_dirs]
    cfg = cfgs[-1]
    rollouts = cfg.cvar or cfg.variance_estimate == "rollout"
    estimate = "Monte Carlo rollouts" if rollouts else "critics at start states"
    measure = f"CVaR_{cfg.cvar_alpha:g} hat" if cfg.cvar else "Lambda_hat(s0)"
    return {**read_curves(run_dirs, [c.warmup for c in cfgs]), "estimate": estimate, "measure": measure}


def _band(ax, x, per_seed, label, color, style=LINE_STYLES[0]):
    """Mean over seeds with its 95% bootstrap CI as a band (seeds on axis 0), in ``style``
    (line style, marker: about ten markers along the curve)."""
    ok = np.isfinite(per_seed).all(axis=0)
    if not ok.any():
        return
    mean, lo, hi = bootstrap_ci(per_seed[:, ok], n_resamples=2000)
    ls, marker = style
    ax.plot(x[ok], mean, color=color, label=label, lw=1.6, ls=ls, marker=marker, ms=4,
            markevery=max(1, int(ok.sum()) // 10))
    ax.fill_between(x[ok], lo, hi, color=color, alpha=0.2, lw=0)


def symlog_axis(ax, values: np.ndarray, delta: float) -> None:
    """A symmetric-log y axis for values of both signs: linear within the decade of ``delta``
    (a round ``linthresh``), ticks at 0 and every k-th decade either side, k such that at most
    ``SYMLOG_TICKS`` are labelled (1e-2, 0 and -1e-2 ran together over eight decades)."""
    from matplotlib.ticker import FixedLocator, NullLocator

    linthresh = 10.0 ** np.floor(np.log10(max(delta, 1e-6)))
    ax.set_yscale("symlog", linthresh=linthresh)
    v = np.abs(values[np.isfinite(values)])
    top = max(float(v.max(initial=0.0)), linthresh)
    decades = np.arange(np.log10(linthresh), np.ceil(np.log10(top)) + 1)
    both = bool((values < 0).any()) + bool((values > 0).any())
    step = max(1, int(np.ceil(len(decades) * both / (SYMLOG_TICKS - 1))))
    kept = 10.0 ** decades[::-1][::step]  # from the largest, which the data reach
    ticks = [0.0] + [t for t in kept if (values > 0).any()] + [-t for t in kept if (values < 0).any()]
    ax.yaxis.set_major_locator(FixedLocator(sorted(ticks)))
    ax.yaxis.set_minor_locator(NullLocator())


def figure_legend(fig, axes) -> None:
    """One legend for the figure below its panels (outside the data), each label once."""
    found = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            found.setdefault(label, handle)
    if found:
        fig.legend(found.values(), found.keys(), loc="outside lower center", ncol=min(len(found), 4), fontsize=8,
                   frameon=False)


def plot_learning(out: Path, protocol: Protocol, scenario, path: Path) -> Path:
    """plots/learning_<NvM>.png: every stage of one scenario of a reproduction."""
    scn = out / scenario_name(scenario)
    drawn = [(st.name, run_curves(jobs)) for st in stages(protocol) if (jobs := jobs_with_metrics(scn / st.name))]
    n, m = scenario
    title = (f"{task_title(protocol.task)} {n},{m}: training curves\n"
             f"mean over {protocol.seeds} seeds, band: 95% bootstrap CI")
    return _plot_curves(drawn, n, m, protocol.episodes, title, path, risk_rows=True)


def plot_run(run_dir: Path) -> Path:
    """RUN_DIR/plots/learning.png: the learning curves of one training run."""
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)[0]
    if not (run_dir / METRICS).exists():
        raise UsageError(f"{run_dir} has no {METRICS} yet: it has not finished its first chunk")
    name = Stage(cfg.algo, cfg.method).name
    title = (f"{run_dir.resolve().name}: {stage_style(name)[0]}, {task_title(cfg.task)} {cfg.adversaries},"
             f"{cfg.good}, training curves\nmean over {cfg.seeds} seeds, band: 95% bootstrap CI")
    return _plot_curves([(name, run_curves([run_dir]))], cfg.adversaries, cfg.good, cfg.episodes, title,
                        run_dir / PLOTS / RUN_PLOT, risk_rows=cfg.constrained)


def _plot_curves(drawn: list[tuple[str, dict]], n: int, m: int, episodes: int, title: str, path: Path,
                 risk_rows: bool) -> Path:
    """Team returns of every stage; with ``risk_rows``, Lambda_hat(s0) against delta and lambda
    of each agent under every RC-MADDPG stage."""
    plt = pyplot()
    from matplotlib.ticker import EngFormatter

    A = n + m
    cols = max(2, A)
    n_rows = 3 if risk_rows else 1
    fig, axes = plt.subplots(n_rows, cols, figsize=(3.6 * cols, 3.0 * n_rows), squeeze=False,
                             constrained_layout=True)
    first_rc = next((name for name, _ in drawn if name != "maddpg"), None)
    for (name, curves), style in zip(drawn, LINE_STYLES * len(drawn)):
        label, color = stage_style(name)
        x, ret = curves["episode"], curves["return_mean"]
        teams = (("good team", slice(n, A)),) + ((("adversary team", slice(0, n)),) if n else ())
        for j, (team, members) in enumerate(teams):
            _band(axes[0, j], x, ret[:, :, members].sum(axis=2), label, color, style)
            axes[0, j].set_title(f"{team}: summed episode return", fontsize=10)
        if name == "maddpg" or not risk_rows:
            continue
        for i, agent in enumerate(curves["agents"]):
            _band(axes[1, i], x, curves["risk_s0"][:, :, i], label, color, style)
            _band(axes[2, i], x, curves["lambda"][:, :, i], label, color, style)
            delta = np.nanmean(curves["delta"][:, :, i])
            axes[1, i].axhline(delta, color="black", ls="--", lw=1.2, label="delta" if name == first_rc else None)
            axes[1, i].set_title(f"{agent}: {curves['measure']}\n(multiplier's estimate: {curves['estimate']})",
                                 fontsize=10)
            v = curves["risk_s0"][:, :, i]
            if np.nanmin(v, initial=np.inf) > 0:  # early values are 100x delta
                axes[1, i].set_yscale("log")
            else:  # a critics' estimate W - Q^2 can be negative
                symlog_axis(axes[1, i], v, delta)
            axes[2, i].set_title(f"{agent}: lambda (multiplier)", fontsize=10)
    for j in range(2 if n else 1, cols):
        axes[0, j].axis("off")
    for i in range(A, cols if risk_rows else A):
        axes[1, i].axis("off")
        axes[2, i].axis("off")
    for ax in axes.ravel():
        if ax.axison:
            ax.set_xlim(0, episodes)
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 60k: five-digit ticks run together
            ax.set_xlabel("training episode")
            ax.grid(alpha=0.3)
    figure_legend(fig, axes.ravel())
    fig.suptitle(title, fontsize=11)
    return save_figure(fig, path)


def plot_scatter(out: Path, protocol: Protocol, path: Path) -> Path:
    """plots/reward_vs_vor.png: every seed's good-team reward against its vor, per scenario,
    with delta and the paper's points."""
    plt = pyplot()

    k = len(protocol.scenarios)
    cols = min(k, 2)
    rows_ = -(-k // cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(5.5 * cols, 4.5 * rows_), squeeze=False, constrained_layout=True)
    for ax, s in zip(axes.ravel(), protocol.scenarios):
        scn = out / scenario_name(s)
        for name in (st.name for st in stages(protocol)):
            summary = read_summary(scn / name)
            if summary is None:
                continue
            good = good_indices(summary)
            vor = np.asarray(summary["per_seed"]["vor"], np.float64)[:, good].sum(axis=1)
            reward = np.asarray(summary["per_seed_team"]["return_mean"], np.float64)[:, summary["teams"].index("good")]
            label, color = stage_style(name)
            ax.scatter(vor, reward, s=28, color=color, alpha=0.8, label=f"{label} (seeds)")
        delta = read_delta(scn)
        if delta is not None:
            ax.axvline(np.asarray(delta)[s[0]:].sum(), color="black", ls="--", lw=1.2, label="delta (good agents)")
        paper = paper_row(protocol, s)
        if paper:
            ax.scatter([paper["uncon_vor"]], [paper["uncon_reward"]], marker="*", s=160, color="tab:blue",
                       edgecolor="black", label="paper, unconstrained")
            ax.scatter([paper["con_vor"]], [paper["con_reward"]], marker="*", s=160, color="tab:orange",
                       edgecolor="black", label="paper, constrained")
        ax.set_title(f"{task_title(protocol.task)} {s[0]},{s[1]}")
        ax.set_xscale("log")  # ours and the paper's differ by orders of magnitude
        ax.set_xlabel("vor of the good agents (summed; log scale)")
        ax.set_ylabel("good team's episode return")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[k:]:
        ax.axis("off")
    figure_legend(fig, axes.ravel())
    fig.suptitle("Reward against vor, every seed (evaluation)", fontsize=11)
    return save_figure(fig, path)


def plot_frontier(points: list[dict], title: str, scenario: str, mode: str, path: Path) -> Path:
    """One panel per agent: return against vor with both 95% CIs, each held lambda labelled."""
    plt = pyplot()

    mine = [p for p in points if (p["scenario"], p["mode"]) == (scenario, mode)]
    agents = list(dict.fromkeys(p["agent"] for p in mine))
    fig, axes = plt.subplots(1, len(agents), figsize=(4.6 * len(agents), 4.2), squeeze=False, constrained_layout=True)
    for ax, agent in zip(axes[0], agents):
        pts = [p for p in mine if p["agent"] == agent]
        for p in pts:
            (v, vlo, vhi), (r, rlo, rhi) = p["vor"], p["return"]
            base = p["lambda"] is None
            ax.errorbar([v], [r], xerr=[[v - vlo], [vhi - v]], yerr=[[r - rlo], [rhi - r]], fmt="*" if base else "o",
                        ms=12 if base else 6, color="tab:blue" if base else "tab:green", capsize=2,
                        label="MADDPG" if base else None)
            if not base:
                ax.annotate(f"{p['lambda']:g}", (v, r), textcoords="offset points", xytext=(4, 4), fontsize=8)
        held = sorted((p for p in pts if p["lambda"] is not None), key=lambda p: p["lambda"])
        ax.plot([p["vor"][0] for p in held], [p["return"][0] for p in held], color="tab:green", lw=1,
                label="held lambda (labelled)")
        if pts[0]["delta"] is not None:
            ax.axvline(pts[0]["delta"], color="black", ls="--", lw=1.2, label="delta")
        ax.set_xscale("log")
        ax.set_title(agent, fontsize=10)
        ax.set_xlabel("vor (log scale)")
        ax.set_ylabel("episode return")
        ax.grid(alpha=0.3)
    figure_legend(fig, axes[0])
    fig.suptitle(f"{title} {scenario}, {mode} mode: reward against risk (mean, 95% CI over seeds)", fontsize=11)
    return save_figure(fig, path)
