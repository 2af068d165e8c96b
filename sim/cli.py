"""Shared command-line plumbing for the project's CLIs.

Bad input to a command is reported in one line on stderr (``prog: error: what is wrong``) and
exit code 2, with no traceback: :class:`OneLineArgumentParser` for flags, :func:`fail` for what
is found later, the ``argparse`` types below for numbers that have a range, and
:func:`check_output_file` / :func:`check_output_dir`, the project's one "can I write here"
check, so that an output path that cannot be written is refused before any work is done (it
creates nothing; the writer makes the missing folders).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path


def one_thread_per_process() -> None:
    """This process's PyTorch intra-op threads and NumPy's BLAS threads set to one: what the
    episodes' CLIs (``scenarios.pickup``, ``scenarios.sweep``, their workers) call in ``main``,
    never a library loader (the counts are the process's, not a module's).

    The IEN runs at batch 1, one frame at a time, beside the physics: one thread is as fast as two
    on a quiet machine (~5 ms per step) and stays so when the cores are busy, where two threads
    spin against each other (5 ms vs 176 ms per step with other jobs on a 2-core machine); the
    planner's small matrix products gain nothing from a second BLAS thread, and with the plan-ahead
    worker on the other core two threads per process spin likewise (docs/CHANGELOG.md)."""
    import threadpoolctl
    import torch

    torch.set_num_threads(1)
    threadpoolctl.threadpool_limits(1, user_api="blas")


def one_line(message: object) -> str:
    """``message`` as one line (runs of whitespace, newlines included, become one space)."""
    return " ".join(str(message).split())


def fail(prog: str, message: object) -> int:
    """Write ``prog: error: message`` (one line) to stderr; returns the exit code 2."""
    sys.stderr.write(f"{prog}: error: {one_line(message)}\n")
    return 2


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line on stderr (no usage dump) and exits 2."""

    def error(self, message: str):
        raise SystemExit(fail(self.prog, message))


def _number(text: str, kind: type, what: str):
    try:
        value = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0 (seeds, indices)."""
    value = _number(text, int, "an integer >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = _number(text, int, "an integer >= 1")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (rates, durations)."""
    value = _number(text, float, "a finite number > 0")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0 (times from the start)."""
    value = _number(text, float, "a finite number >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _can_create_in(folder: Path) -> bool:
    """A file can be made in ``folder`` (tried: permissions alone do not tell, e.g. for root, on a
    read-only file system or in /proc); the probe is removed at once."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def _check_writable_below(folder: Path, flag: str, shown: Path) -> None:
    """The nearest existing folder at or above ``folder`` is one this process can write in (so
    ``folder`` and the missing folders on the way can be created); ``shown`` is the path named.
    Nothing is left behind: the caller makes the folders when it writes."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{flag} {shown}: cannot write there, {existing} is a file, not a folder")
    if not _can_create_in(existing):
        raise ValueError(f"{flag} {shown}: cannot write there, folder {existing} is not writable")


def check_output_file(path: str | os.PathLike, flag: str, suffixes: tuple[str, ...] = ()) -> Path:
    """Refuse (ValueError naming ``flag``) an output file path that cannot be written: a folder,
    one below a file or an unwritable folder, or one without one of ``suffixes``."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {p} is a folder; give a file name")
    if suffixes and p.suffix.lower() not in suffixes:
        raise ValueError(f"{flag} {p}: the file name must end in {' or '.join(suffixes)}")
    if p.exists() and not p.is_file():
        raise ValueError(f"{flag} {p} exists and is not a regular file")
    _check_writable_below(p.parent, flag, p)
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{flag} {p}: the file is not writable")
    return p


def check_output_dir(path: str | os.PathLike, flag: str) -> Path:
    """Refuse (ValueError naming ``flag``) an output folder that cannot be created or written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p} exists and is not a folder")
    _check_writable_below(p, flag, p)
    return p
