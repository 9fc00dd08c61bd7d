"""Progress display for long jobs: episodes, frames/s, ETA and recent returns.

A live bar on a terminal; one plain line per update elsewhere (logs, CI), at most
every ``line_seconds``, so a job is never silent and never floods its log.
"""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


class ProgressReporter:
    def __init__(self, total_episodes: int, seeds: int, episode_steps: int, quiet: bool = False, start_episode: int = 0,
                 line_seconds: float = 10.0, label: str = "train"):
        self.total, self.seeds, self.quiet = total_episodes, seeds, quiet
        self.episode_steps = episode_steps
        self.start_episode = self.episode = start_episode
        self.line_seconds, self.label = line_seconds, label
        self.console = Console(stderr=True)
        self.live = self.console.is_terminal and not quiet
        self._t0 = self._last_line = None
        self._bar = None

    def __enter__(self):
        self._t0 = time.monotonic()
        self._last_line = -1e9
        if self.live:
            self._bar = Progress(
                TextColumn(f"[bold]{self.label}[/] episodes"), BarColumn(), MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                TextColumn("{task.fields[returns]}"), console=self.console, transient=False,
            )
            self._bar.__enter__()
            self._task = self._bar.add_task("", total=self.total, completed=self.episode, rate="", returns="")
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def update(self, episode: int, returns: dict[str, float]) -> None:
        self.episode = episode
        elapsed = max(time.monotonic() - self._t0, 1e-9)
        fps = (episode - self.start_episode) * self.episode_steps / elapsed  # frames/s of one seed
        remaining = (self.total - episode) * self.episode_steps / fps if fps > 0 else float("nan")
        ret = "  ".join(f"{k} {v:+.2f}" for k, v in returns.items())
        rate = f"{fps:,.0f} frames/s/seed ({fps * self.seeds:,.0f} total)"
        if self._bar is not None:
            self._bar.update(self._task, completed=episode, rate=rate, returns=f"return {ret}")
        elif not self.quiet and (time.monotonic() - self._last_line >= self.line_seconds or episode >= self.total):
            self._last_line = time.monotonic()
            print(
                f"[{self.label}] episode {episode}/{self.total}  {rate}  ETA {_hms(remaining)}  return {ret}",
                file=sys.stderr, flush=True,
            )


def _hms(seconds: float) -> str:
    if seconds != seconds:  # nan
        return "--:--"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"
