"""Results from worker processes, as ``sim.record`` and ``scenarios.sweep`` run them: each worker
puts ``("ok", value)`` or ``("error", exception)`` on a results queue (a leaf module)."""

from __future__ import annotations

import queue
from collections.abc import Iterator


class WorkerDied(RuntimeError):
    """A worker process ended without answering (killed, or crashed in native code)."""


def results_of(results, procs: list, n: int, poll_s: float = 0.5) -> Iterator:
    """The ``n`` values the processes ``procs`` put on ``results``, as they come; a worker's
    exception is raised here, and so is :class:`WorkerDied` when the workers end (one of them
    with a non-zero exit code, or all of them) before every value came."""
    for _ in range(n):
        while True:
            try:
                kind, value = results.get(timeout=poll_s)
                break
            except queue.Empty:
                codes = [p.exitcode for p in procs]
                if any(c not in (None, 0) for c in codes) or all(c is not None for c in codes):
                    try:  # (a value already on its way)
                        kind, value = results.get(timeout=2 * poll_s)
                        break
                    except queue.Empty:
                        raise WorkerDied(f"a worker process ended without its results (exit codes {codes})") from None
        if kind == "error":
            raise value
        yield value
