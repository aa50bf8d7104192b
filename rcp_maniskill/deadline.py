"""When a job must stop: its budget's end, or a scheduler's SIGTERM, whichever comes first.

A cluster's wall-time limit, a spot instance's reclaim notice, `systemctl stop` and `docker stop`
send SIGTERM some seconds to minutes before SIGKILL (Slurm: `#SBATCH --signal=B:TERM@300`). A
training stage that sees it stops at its next step and carries its run to the next job as at its
budget's end (`carry.py`); an evaluation stage starts no further cell; any other stage runs on to
its end, and the job starts no further stage. A SIGKILL cannot be trapped:
it leaves the run's local partial checkpoint, which is lost with the machine.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator


class Deadline:
    """A wall-clock end (`time.time()`; None: no end) that `stop_now` brings forward to now."""

    def __init__(self, at: float | None = None):
        self.at = at
        self.signalled: str | None = None  # the signal's name, once one came

    def passed(self) -> bool:
        return self.signalled is not None or (self.at is not None and time.time() >= self.at)

    def fits(self, seconds: float) -> bool:
        """Whether work of `seconds` started now ends before the deadline."""
        return self.signalled is None and (self.at is None or time.time() + seconds <= self.at)

    def stop_now(self, reason: str) -> None:
        self.signalled = reason


def as_deadline(deadline: float | Deadline | None) -> Deadline | None:
    """A `time.time()` value as a `Deadline` (callers may give either)."""
    return Deadline(deadline) if isinstance(deadline, (int, float)) else deadline


@contextlib.contextmanager
def sigterm_stops(deadline: Deadline) -> Iterator[Deadline]:
    """While inside, SIGTERM brings `deadline` forward to now instead of ending the process (in the
    main thread only, where Python runs signal handlers; elsewhere the default stays)."""
    if threading.current_thread() is not threading.main_thread():
        yield deadline
        return
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: deadline.stop_now("SIGTERM"))
    try:
        yield deadline
    finally:
        signal.signal(signal.SIGTERM, previous)
