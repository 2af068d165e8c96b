"""Recorded wrist paths as CSV (``python -m sim.record --kinematics FILE.csv | DIR``): one reach
per file, columns ``t_s, x_m, y_m, z_m, aperture_m`` [, ``wrist_roll_rad``], validated on read."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np

from sim.cli import one_line


def read_kinematics_csv(path: Path) -> dict:
    """Columns t_s, x_m, y_m, z_m, aperture_m [, wrist_roll_rad]; validated (ValueError, one line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder, not a CSV file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a CSV text file (not UTF-8)") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not text.strip():
        raise ValueError(f"{path}: empty file")
    try:
        with warnings.catch_warnings():  # (genfromtxt warns on stderr about odd rows; they fail below)
            warnings.simplefilter("ignore")
            data = np.genfromtxt(io.StringIO(text), delimiter=",", names=True, dtype=float, autostrip=True)
    except (ValueError, IndexError) as exc:
        raise ValueError(f"{path}: cannot read as CSV ({one_line(exc)})") from None
    if data.dtype.names is None:
        raise ValueError(f"{path}: no header row")
    names = set(data.dtype.names)
    need = ("t_s", "x_m", "y_m", "z_m", "aperture_m")
    missing = [c for c in need if c not in names]
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; has {sorted(names)}")
    data = np.atleast_1d(data)
    if len(data) < 2:
        raise ValueError(f"{path}: needs at least 2 rows")
    cols = {c: np.asarray(data[c], float) for c in data.dtype.names}
    for c, v in cols.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{path}: column {c} has empty or non-numeric values")
    if not np.all(np.diff(cols["t_s"]) > 0):
        raise ValueError(f"{path}: t_s must increase")
    if np.any(cols["aperture_m"] < 0) or np.any(cols["aperture_m"] > 0.3):
        raise ValueError(f"{path}: aperture_m must be within 0..0.3 m")
    return {"t_s": cols["t_s"], "xyz_m": np.stack([cols["x_m"], cols["y_m"], cols["z_m"]], 1),
            "aperture_m": cols["aperture_m"], "wrist_roll_rad": cols.get("wrist_roll_rad")}


def kinematics_files(folder: Path) -> list[Path]:
    """The ``.csv`` files of a --kinematics folder, in file-name order (trial i replays the i-th)."""
    return sorted((p for p in Path(folder).iterdir() if p.suffix.lower() == ".csv" and p.is_file()),
                  key=lambda p: p.name)
