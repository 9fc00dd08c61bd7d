"""Progress of a long job on one line: the phase it is in ("compiling ...") and for how long,
or the episodes done of the total with an ETA, the rate and the recent returns.

On a terminal a live line as wide as the terminal, its clock moving during a phase too;
elsewhere (logs, CI) a plain line of at most 80 columns when a phase begins and at most every
``line_seconds`` while it lasts or while counting, so a job is never silent and never floods
its log. A line too long for its width shortens the returns first (ending in "…"), then drops
its least important fields; the bar keeps its width (``BAR_WIDTH``) whatever the rest says.
The rate, and so the ETA, is measured on the work alone: the time spent in phases (compiling)
is left out of it, and so is a faster start (a training's warm-up): until the work has run
at its lasting rate the ETA reads "ETA …" (unknown), never the warm-up's optimistic guess.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time

from rich.console import Console
from rich.live import Live
from rich.text import Text

PLAIN_WIDTH = 80
BAR = None  # the bar's place among a line's fields
BAR_WIDTH = 20  # columns of the bar, whatever the length of the other fields


class Shrink(str):
    """A field's text that may be shortened (to no fewer than ``SHRINK_MIN`` columns, ending
    in "…") before its field is dropped: the returns, whose length varies with their values."""


SHRINK_MIN = 12


def fit(fields: list[tuple[int, str | None]], width: int, done: float = 0.0) -> str:
    """Join ``(rank, text)`` fields with two spaces into at most ``width`` columns, making room
    at the highest rank (the least important) first, the last of equal ranks first: a
    :class:`Shrink` text is shortened to what fits, any other field dropped. A field whose text
    is ``BAR`` is a progress bar of ``BAR_WIDTH`` columns (``done`` in [0, 1])."""
    fields = list(fields)

    def length(fs):
        return sum(BAR_WIDTH if t is BAR else len(t) for _, t in fs) + 2 * (len(fs) - 1)

    while len(fields) > 1 and length(fields) > width:
        worst = max(range(len(fields)), key=lambda i: (fields[i][0], i))
        rank, text = fields[worst]
        keep = len(text) - (length(fields) - width) if isinstance(text, Shrink) else 0
        if keep >= SHRINK_MIN:
            fields[worst] = (rank, text[:keep - 1] + "…")
        else:
            del fields[worst]
    parts = []
    for _, text in fields:
        if text is BAR:
            k = round(BAR_WIDTH * min(max(done, 0.0), 1.0))
            text = "━" * k + "─" * (BAR_WIDTH - k)
        parts.append(text)
    return "  ".join(parts)[:width]


def hms(seconds: float) -> str:
    """``m:ss``, or ``h:mm:ss`` from an hour; ``-:--`` when unknown."""
    if not math.isfinite(seconds):
        return "-:--"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """``with Progress(...) as p:`` then ``with p.phase("compiling ..."):`` around work that
    counts nothing, and ``p.update(episode, returns)`` after each chunk of episodes."""

    def __init__(self, label: str, total: int = 0, start: int = 0, seeds: int = 1, episode_steps: int = 1,
                 quiet: bool = False, line_seconds: float = 10.0):
        self.label, self.total, self.done = label, total, start
        self.seeds, self.episode_steps = seeds, episode_steps
        self.quiet, self.line_seconds = quiet, line_seconds
        self.returns: dict[str, float] = {}
        self.console = Console(stderr=True)
        self._live = None
        self._phase: tuple[str, float] | None = None  # (text, start) while in a phase
        self._work_seconds, self._work_done, self._steady = 0.0, 0, False
        self._mark = (time.monotonic(), start)  # the last (time, episode) the work is measured from
        self._t0 = time.monotonic()
        self._last_line = -math.inf

    def __enter__(self):
        self._t0 = time.monotonic()
        self._mark = (self._t0, self.done)
        if self.console.is_terminal and not self.quiet:
            self._live = Live(console=self.console, get_renderable=lambda: Text(self.line(self.console.width)),
                              refresh_per_second=4)
            self._live.__enter__()
        return self

    def __exit__(self, *exc):
        if self._live is not None:
            self._live.__exit__(*exc)
            self._live = None

    @contextlib.contextmanager
    def phase(self, text: str):
        """Show ``text ...`` and the time it has taken while the block runs: on a terminal the
        live line's clock moves; in a log a line when it begins and then every ``line_seconds``."""
        self._phase = (text, time.monotonic())
        self._plain(self.line(PLAIN_WIDTH))
        ended = threading.Event()
        ticker = threading.Thread(target=self._tick, args=(ended,), daemon=True)
        ticker.start()
        try:
            yield
        finally:
            ended.set()
            ticker.join()
            self._phase = None
            self._mark = (time.monotonic(), self.done)

    def _tick(self, ended: threading.Event) -> None:
        """While a phase lasts: redraw the live line every quarter second (so its clock moves
        even where the work leaves the live display's own refresh little time), or print a
        plain line every ``line_seconds``."""
        wait = 0.25 if self._live is not None else self.line_seconds
        while not ended.wait(wait):
            if self._live is not None:
                self._live.refresh()
            else:
                self._plain(self.line(PLAIN_WIDTH))

    def update(self, done: int, returns: dict[str, float] | None = None, steady: bool = True) -> None:
        """``done`` episodes (per seed) of ``total`` are finished; ``returns`` to show beside them.
        ``steady``: the work since the last update ran at the job's lasting rate (training: it
        updated the networks); once some has, the rate is measured on that alone."""
        now = time.monotonic()
        t, d = self._mark
        if steady and not self._steady:  # the faster warm-up says nothing about what is left
            self._work_seconds, self._work_done, self._steady = 0.0, 0, True
        if steady or not self._steady:
            self._work_seconds += now - t
            self._work_done += done - d
        self._mark = (now, done)
        self.done, self.returns = done, returns or {}
        if now - self._last_line >= self.line_seconds or done >= self.total:
            self._last_line = now
            self._plain(self.line(PLAIN_WIDTH))

    def line(self, width: int) -> str:
        """The line as it stands, at most ``width`` columns (the bar only on a live line)."""
        now = time.monotonic()
        label = f"[{self.label}]"
        if self._phase is not None:
            text, since = self._phase
            return fit([(0, label), (0, f"{text} ..."), (1, hms(now - since))], width)
        rate = self._work_done / self._work_seconds if self._work_seconds > 0 else math.nan  # episodes/s per seed
        eta = (self.total - self.done) / rate if rate > 0 and self._steady else math.nan
        # rank: the episode count matters most, then the ETA, the label, the bar, the returns, ...
        fields = [(2, label), (0, f"episode {self.done:,}/{self.total:,}")]
        if self._live is not None:
            fields.append((3, BAR))
        fields.append((1, f"ETA {hms(eta) if math.isfinite(eta) else '…'}"))
        if self.returns:
            fields.append((4, Shrink("return " + " ".join(f"{k} {v:+.2f}" for k, v in self.returns.items()))))
        if rate > 0:
            per_seed = f"{rate * self.episode_steps:,.0f} frames/s"
            fields.append((5, per_seed + (f" x {self.seeds} seeds" if self.seeds > 1 else "")))
        fields.append((6, f"{hms(now - self._t0)} elapsed"))
        return fit(fields, width, self.done / self.total if self.total else 0.0)

    def _plain(self, text: str) -> None:
        if self._live is None and not self.quiet:
            self.console.print(text, markup=False, highlight=False, soft_wrap=True)
