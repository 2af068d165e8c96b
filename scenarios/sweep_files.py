"""The sweep folder's file format (docs/episode-format.md): ``sweep.json`` (the grid),
``episodes.jsonl`` (one record per episode) and ``summary.json``.

A leaf module: ``scenarios.sweep`` writes these files and ``scenarios.report`` reads them, and
neither has to import the other.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path

from scenarios.config import PickupError

FORMAT_VERSION = 1
BASE_AXES = ("latency_ms", "jitter_ms", "th_target", "estimator", "checkpoint")
# the eye tracker's study settings (sim.gaze.TRACKER_SETTINGS): a cell's are None where not given
# (each user's own); a sweep.json holds them only where given, so older folders keep their grid
GAZE_AXES = ("gaze_accuracy_deg", "gaze_lead_s", "gaze_lookahead_rate")
GRID_AXES = (*BASE_AXES, *GAZE_AXES)  # the flags that vary by cell


class SweepError(PickupError):
    """A bad option, folder or file of the sweep: reported as one line, no traceback."""


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


@dataclass(frozen=True)
class Cell:
    """One combination of the grid's flags."""

    latency_ms: float
    jitter_ms: float
    th_target: float
    estimator: str
    checkpoint: str | None  # the IEN's checkpoint (ien, ien-adaptive, auto); None for the other estimators, which read none
    gaze_accuracy_deg: float | None = None  # the eye tracker's, for every user; None: each user's own
    gaze_lead_s: float | None = None
    gaze_lookahead_rate: float | None = None

    def label(self) -> str:
        ck = f" ({Path(self.checkpoint).name})" if self.checkpoint else ""
        gaze = "".join(f", {a} {getattr(self, a):g}" for a in GAZE_AXES if getattr(self, a) is not None)
        return (f"latency {self.latency_ms:g} ms, jitter {self.jitter_ms:g} ms, th_target {self.th_target:g}, "
                f"{self.estimator}{ck}{gaze}")

    def to_json(self) -> dict:
        """The cell as its records and summary.json hold it: the tracker settings only where given."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in GAZE_AXES or v is not None}

    def gaze(self) -> tuple:
        """The cell's tracker settings (what its trials' gaze is made with)."""
        return tuple(getattr(self, a) for a in GAZE_AXES)


def episode_key(cell: Cell, trial: int, mode: str) -> tuple:
    """What names an episode of a sweep: its cell's flags, its trial and its mode."""
    return (*dataclasses.astuple(cell), trial, mode)


def record_key(record: dict) -> tuple:
    return episode_key(Cell(**record["cell"]), record["trial"], record["mode"])


def read_grid(folder: Path) -> dict | None:
    path = folder / "sweep.json"
    if not path.is_file():
        return None
    try:
        grid = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SweepError(f"{path}: not a sweep grid ({exc})") from None
    if not isinstance(grid, dict):
        raise SweepError(f"{path}: not a sweep grid (not a JSON object)")
    return grid


def read_records(path: Path, repair: bool = False) -> list[dict]:
    """episodes.jsonl's records. A last line cut off mid-write (a killed run) is left out, and with
    ``repair`` cut from the file so that appending goes on cleanly; any other bad line is an error."""
    raw = path.read_bytes()
    end = raw.rfind(b"\n") + 1
    if repair and end < len(raw):
        with open(path, "r+b") as f:
            f.truncate(end)
    records = []
    for n, line in enumerate(raw[:end].decode("utf-8", "replace").splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise SweepError(f"{path} line {n}: not a JSON record ({exc.msg})") from None
        if not (isinstance(rec, dict) and {"cell", "trial", "mode", "episode"} <= rec.keys()
                and isinstance(rec["cell"], dict) and set(BASE_AXES) <= set(rec["cell"]) <= set(GRID_AXES)):
            raise SweepError(f"{path} line {n}: not a sweep episode record (cell, trial, mode, episode)")
        records.append(rec)
    return records


class SweepFolder:
    """DIR of ``--out``: the grid, the records appended as episodes end, the summary and the plots."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.episodes = self.out / "episodes.jsonl"

    def claim(self, grid: dict) -> None:
        """Write the grid into a new folder; refuse one made with another grid, naming the flag."""
        old = read_grid(self.out)
        if old is None:
            if self.episodes.exists():
                raise SweepError(f"--out {self.out} has episodes.jsonl but no sweep.json: not a folder this sweep made")
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "sweep.json").write_text(json.dumps(grid, indent=2) + "\n")
            return
        for name, value in [*grid.items(), *[(k, None) for k in old if k not in grid]]:
            if old.get(name) != value:
                where = "format_version" if name == "format_version" else flag(name)
                raise SweepError(f"--out {self.out} holds a sweep with another grid: {where} is {shown(old.get(name))} "
                                 f"there, {shown(value)} here (give another --out, or that folder's flags)")

    def finished(self) -> list[dict]:
        return read_records(self.episodes, repair=True) if self.episodes.exists() else []

    def drop(self, keys: set[tuple]) -> None:
        """Rewrite episodes.jsonl without the records of these (cell, trial, mode) keys (in a
        temporary file first: a kill leaves the old file or the new one, never half of one)."""
        kept = [rec for rec in self.finished() if record_key(rec) not in keys]
        tmp = self.episodes.with_name(self.episodes.name + ".tmp")
        tmp.write_text("".join(json.dumps(rec) + "\n" for rec in kept))
        os.replace(tmp, self.episodes)

    def append(self, record: dict) -> None:
        with open(self.episodes, "a") as f:
            f.write(json.dumps(record) + "\n")

    def write_summary(self, summary: dict) -> None:
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def shown(value) -> str:
    """A sweep.json value as the flags give it."""
    if isinstance(value, list):
        return " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return str(value)
