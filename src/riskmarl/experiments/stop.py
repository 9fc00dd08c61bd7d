"""Stopping on SIGINT (Ctrl-C) or SIGTERM (what schedulers and Ray send) at a safe point.

Inside ``with armed():`` the first signal only asks the work to stop: the training loop
asks :func:`requested` after every chunk, and if it says so writes a checkpoint and raises
:class:`~riskmarl.errors.Interrupted`. A second signal raises ``Interrupted`` at once.
Outside, the signals keep their default effect. Signal handlers exist only in the main
thread; elsewhere (a Ray task's thread) ``armed`` does nothing.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading

from riskmarl.errors import Interrupted

SIGNALS = (signal.SIGINT, signal.SIGTERM)

_received: int | None = None  # the first signal since the outermost ``armed`` began
_depth = 0  # nesting of ``armed`` (reproduce arms around the trainings it runs)


def requested() -> int | None:
    """The signal that asked the work to stop, or None."""
    return _received


def _handler(signum, frame) -> None:
    global _received
    name = signal.Signals(signum).name
    if _received is not None:
        raise Interrupted(signum, f"stopped at once by a second {name}")
    _received = signum
    print(f"riskmarl: {name}: stopping at the end of this training chunk, with a checkpoint, or of this "
          f"evaluation; {name} again stops at once", file=sys.stderr, flush=True)


@contextlib.contextmanager
def armed():
    """Within the block, SIGINT and SIGTERM ask for a stop instead of stopping (see the module)."""
    global _received, _depth
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _depth:
        _depth += 1
        try:
            yield
        finally:
            _depth -= 1
        return
    previous = {s: signal.signal(s, _handler) for s in SIGNALS}
    _received, _depth = None, 1
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _received, _depth = None, 0


def check(before: str) -> None:
    """A safe point: raise Interrupted if a stop was asked for, before ``before`` begins."""
    if _received is not None:
        raise Interrupted(_received, f"{signal.Signals(_received).name}: stopped before {before}")
