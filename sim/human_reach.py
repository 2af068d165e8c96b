"""Real human reaches as kinematics CSVs for ``python -m sim.record --kinematics``.

    python -m sim.human_reach --out DIR [--tsv PATH]

Reads the motion-captured reach-to-grasp movements of one person
(``../shared/data/human_reach/rtg_trials_00-29.tsv`` next to the repository by default, see the
README there) and writes one CSV per usable trial, ``DIR/reach_NN.csv`` (NN = the mocap trial
number), with the columns ``t_s, x_m, y_m, z_m, aperture_m`` that
:func:`sim.kinematics_csv.read_kinematics_csv` reads:

- the path is the thumb-index midpoint and the aperture the thumb-index distance, both cleaned,
  put on the 200 Hz grid and smoothed exactly as the calibration does it
  (:func:`sim.calibration.load_human_trials`, ``sim.calibration.smooth``), in metres;
- it is cut from ``PRE_ONSET_SAMPLES`` grid samples (10 ms) before the movement onset to
  ``POST_END_S`` (100 ms) after the movement end, or less where the hand speeds up again (the
  grasp's adjustments after the end), onset and end as :func:`sim.calibration.reach_statistics`
  measures them (5 % of the peak speed of the outward reach), and ``t_s`` starts at 0. Frame 0 of
  a replay is then the onset, as in our motion-triggered recordings (docs/user-model.md); the
  replay holds the last pose after the CSV's end;
- trials whose movement end cannot be measured (``reach_statistics`` returns None: the end
  falls in a > 100 ms gap of valid samples; 5 of the 30) are skipped and listed.

Axes. The CSV frame is the user's room frame: x forward, y left, z up (right-handed), and
``sim.user.kinematics_reach`` keeps the CSV's +z as close to room up as it can. The mocap
frame is x right, y **up**, z toward the person (the object is at depth z = -350 mm): CSV
``(x, y, z) = (-Z, -X, +Y)`` of the mocap, a rotation (no mirror, so the right hand's outward
bow stays on its right). The evidence, all 25 usable trials (numbers from this data):

- the hand rests on a surface along Y: over each whole trial (rest, reach, grasp, return) Y
  never drops more than 1.3 mm below its resting value (median 0.2 mm), while X and Z pass
  theirs by up to 45 and 39 mm; the rest height is also the steadiest across trials (sd 10 mm
  in Y, 14 in X, 26 in Z);
- the grip is level in Y: at the maximum grip aperture (55-102 mm) the index-thumb vector is
  (4..61, -10..+5, -84..-53) mm, within 7 deg of horizontal, front-to-back across the object's
  depth (``RelDepthObj`` is the size along Z);
- the bow goes up: the largest deviation from the onset->end chord points along the part of Y
  perpendicular to the chord (cosine 0.91 mean, >= 0.56 in every trial; X's part 0.83, Z's
  0.34). In raw axes the deviation is largest along X (58 % of its square, Y 30 %) only because
  the chord itself runs mostly along Y (the hand rises 37 cm from the desk to an object 19
  cm left of and 21 cm beyond the resting hand), so a perpendicular bow cannot have much Y;
- the grasp end lies at Z = -351 +- 20 mm, the object's ``AbsDepth`` (-350): Z is depth, and the
  kinesis package the data come from uses x right, y up, z depth.

Bad input (a missing or unreadable TSV, no usable trial, ``--out`` a file) is one line
``python -m sim.human_reach: error: ...`` with exit status 2.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from sim.calibration import (
    GRID_DT_S,
    HUMAN_TSV,
    gap_checker,
    load_human_trials,
    reach_statistics,
    smooth,
)
from sim.cli import OneLineArgumentParser, check_output_dir, fail, one_line

PROG = "python -m sim.human_reach"
PRE_ONSET_SAMPLES = 2  # grid samples (5 ms each) of rest kept before the onset
POST_END_S = 0.10  # kept after the movement end (the replay then holds the last pose)
# rows: the CSV's x (forward), y (left), z (up) from the mocap's X (right), Y (up), Z (backward)
MOCAP_TO_CSV = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
CSV_HEADER = "t_s,x_m,y_m,z_m,aperture_m"


def reach_window(trial: dict) -> dict | None:
    """One cleaned trial (:func:`sim.calibration.load_human_trials`) on the calibration's 200 Hz
    grid with the onset and end grid indices of ``reach_statistics``, or None when its end
    cannot be measured. Keys: ``t_s`` (grid), ``midpoint_mm`` (G,3), ``aperture_mm`` (G,),
    ``speed_mm_s`` (G,), ``onset``, ``end``, ``threshold_mm_s`` (5 % of the peak speed)."""
    t, mid, ap = trial["t_s"], trial["midpoint_mm"], trial["aperture_mm"]
    stats = reach_statistics(t, mid, ap, gap_checker(t))
    if stats is None:
        return None
    tu = np.arange(t[0], t[-1], GRID_DT_S)  # the grid and smoothing of reach_statistics
    grid = np.stack([smooth(np.interp(tu, t, c)) for c in np.column_stack([mid, ap]).T], 1)
    speed = np.linalg.norm(np.gradient(grid[:, :3], tu, axis=0), axis=1)
    # reach_statistics gives the onset and end as fractions of the time from the peak speed,
    # the fastest point of the outward reach (before the hand is farthest from its start)
    farthest = int(np.argmax(np.linalg.norm(grid[:, :3] - grid[0, :3], axis=1)))
    peak = int(np.argmax(speed[: farthest + 1]))
    if not np.isclose(speed[peak], stats["peak_speed_mm_s"]):
        raise RuntimeError(f"trial {trial['trial']}: the grid differs from sim.calibration.reach_statistics'")
    onset = peak - int(round(stats["peak_speed_fraction"] * stats["duration_s"] / GRID_DT_S))
    end = onset + int(round(stats["duration_s"] / GRID_DT_S))
    return {"t_s": tu, "midpoint_mm": grid[:, :3], "aperture_mm": grid[:, 3], "speed_mm_s": speed,
            "onset": onset, "end": end, "threshold_mm_s": 0.05 * float(speed[peak])}


def kinematics_rows(window: dict) -> dict[str, np.ndarray]:
    """The CSV's columns: the window cut around the reach, in metres, in the CSV frame. The cut
    ends ``POST_END_S`` after the movement end, or earlier where the hand speeds up again (above
    the onset/end threshold), so the pose the replay holds is the grasp's."""
    lo = max(window["onset"] - PRE_ONSET_SAMPLES, 0)
    end = window["end"]
    after = window["speed_mm_s"][end: end + int(round(POST_END_S / GRID_DT_S)) + 1] > window["threshold_mm_s"]
    hi = end + (int(np.argmax(after)) - 1 if after.any() else len(after) - 1)
    cut = slice(lo, hi + 1)
    return {"t_s": window["t_s"][cut] - window["t_s"][lo],
            "xyz_m": window["midpoint_mm"][cut] @ MOCAP_TO_CSV.T / 1000.0,
            "aperture_m": window["aperture_mm"][cut] / 1000.0}


def write_kinematics_csv(path: Path, rows: dict[str, np.ndarray]) -> Path:
    """Write ``rows`` (t_s, xyz_m, aperture_m) as a CSV; atomically (a partial file, renamed)."""
    lines = [CSV_HEADER] + [f"{t:.3f},{x:.6f},{y:.6f},{z:.6f},{a:.6f}" for t, (x, y, z), a in
                            zip(rows["t_s"], rows["xyz_m"], rows["aperture_m"])]
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_trials(tsv: Path) -> list[dict]:
    """:func:`sim.calibration.load_human_trials`, with unreadable input as a one-line ValueError."""
    if not tsv.is_file():
        what = "no such file" if not tsv.exists() else "is a folder" if tsv.is_dir() else "not a regular file"
        raise ValueError(f"--tsv {tsv}: {what}, not the mocap TSV")
    if tsv.stat().st_size == 0:
        raise ValueError(f"--tsv {tsv}: empty file")
    try:
        with warnings.catch_warnings():  # (genfromtxt warns on stderr about odd rows; they fail below)
            warnings.simplefilter("ignore")
            trials = load_human_trials(tsv)
    except (OSError, ValueError, KeyError, IndexError, TypeError, UnicodeDecodeError) as exc:
        raise ValueError(f"--tsv {tsv}: cannot read it as the mocap TSV ({one_line(exc)})") from None
    if not trials:
        raise ValueError(f"--tsv {tsv}: no trials in the file")
    return trials


def export(tsv: Path, out: Path) -> tuple[list[Path], list[int]]:
    """Write ``out/reach_NN.csv`` for every usable trial of ``tsv``; returns the files written
    and the numbers of the trials skipped (movement end not measurable)."""
    written, skipped, windows = [], [], []
    for trial in read_trials(tsv):
        window = reach_window(trial)
        if window is None:
            skipped.append(trial["trial"])
        else:
            windows.append((trial["trial"], window))
    if not windows:
        raise ValueError(f"--tsv {tsv}: no usable trial (the movement end is not measurable in any of its "
                         f"{len(skipped)} trials)")
    out.mkdir(parents=True, exist_ok=True)
    for number, window in windows:
        written.append(write_kinematics_csv(out / f"reach_{number:02d}.csv", kinematics_rows(window)))
    return written, skipped


def main(argv: list[str] | None = None) -> int:
    ap = OneLineArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for reach_NN.csv")
    ap.add_argument("--tsv", type=Path, default=None,
                    help="the mocap TSV (default: ../shared/data/human_reach/rtg_trials_00-29.tsv next to the repository)")
    ns = ap.parse_args(argv)
    tsv = ns.tsv if ns.tsv is not None else HUMAN_TSV
    try:
        check_output_dir(ns.out, "--out")
        written, skipped = export(tsv, ns.out)
    except ValueError as exc:
        return fail(PROG, exc)
    except OSError as exc:
        return fail(PROG, f"cannot write to {ns.out}: {exc.strerror or exc}")
    print(f"wrote {len(written)} kinematics CSVs to {ns.out} ({written[0].name} .. {written[-1].name}); "
          f"skipped mocap trials {skipped} (movement end not measurable)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
