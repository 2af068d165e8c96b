"""Calibration of the reach generator against real reach-to-grasp movements.

``human_statistics()`` reads ``shared/data/human_reach/rtg_trials_00-29.tsv`` (thumb and index
markers, ~85 Hz) and ``generator_statistics()`` runs the generator on reaches of the same size
(0.40-0.50 m, objects 20/30/40 mm); both go through the same ``reach_statistics`` so the
numbers compare like with like:

- movement onset/end: speed of the thumb-index midpoint above 5 % of its peak (the peak is the
  fastest point before the hand is farthest from its start, i.e. of the outward reach);
- duration (s), time of peak speed and of maximum grip aperture as fractions of it;
- maximum grip aperture (thumb-index distance, mm);
- path curvature: largest distance of the path from the onset->end chord / chord length.

Cleaning of the human data (documented in docs/user-model.md): time stamps that go backwards
or jump by > 70 ms are replaced by the median sample interval; occluded samples, the first
sample and samples reached at > 3 m/s (marker swaps) are dropped; positions are linearly
interpolated onto a 200 Hz grid and smoothed with a 20 ms Gaussian. A trial whose movement end
falls inside a gap of > 100 ms with no valid sample is excluded (its end is not measurable).

Run ``python scripts/calibrate_user.py`` for the side-by-side table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sim.user import ReachGoal, UserStyle, reach_trajectory, sample_reach

HUMAN_TSV = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "human_reach" / "rtg_trials_00-29.tsv"
STAT_NAMES = ("duration_s", "peak_speed_fraction", "mga_fraction", "mga_mm", "path_curvature")
GRID_DT_S = 0.005
SMOOTH_SD_S = 0.020


def human_tsv_path() -> Path:
    """The human data, next to the repository (``../shared/data/human_reach``)."""
    if HUMAN_TSV.is_file():
        return HUMAN_TSV
    raise FileNotFoundError(f"human reach data not found at {HUMAN_TSV}")


def smooth(x: np.ndarray) -> np.ndarray:
    """``x`` on the 200 Hz grid smoothed with the calibration's Gaussian (SMOOTH_SD_S)."""
    sd = SMOOTH_SD_S / GRID_DT_S
    k = np.arange(-int(4 * sd), int(4 * sd) + 1)
    g = np.exp(-0.5 * (k / sd) ** 2)
    g /= g.sum()
    pad = len(k) // 2
    return np.convolve(np.pad(x, pad, mode="edge"), g, mode="valid")


def reach_statistics(t_s: np.ndarray, midpoint_mm: np.ndarray, aperture_mm: np.ndarray,
                     valid_grid: np.ndarray | None = None) -> dict[str, float] | None:
    """Statistics of one outward reach, or None when its end cannot be measured.

    ``t_s`` must be increasing; samples are interpolated onto a 200 Hz grid and smoothed.
    ``valid_grid(tu) -> bool array`` marks grid times backed by real samples (for gaps).
    """
    tu = np.arange(t_s[0], t_s[-1], GRID_DT_S)
    mid = np.stack([smooth(np.interp(tu, t_s, midpoint_mm[:, j])) for j in range(3)], 1)
    ap = smooth(np.interp(tu, t_s, aperture_mm))
    speed = np.linalg.norm(np.gradient(mid, tu, axis=0), axis=1)
    far = int(np.argmax(np.linalg.norm(mid - mid[0], axis=1)))
    peak = int(np.argmax(speed[: far + 1]))
    thr = 0.05 * speed[peak]
    on = peak
    while on > 0 and speed[on] > thr:
        on -= 1
    end = peak
    ok = valid_grid(tu) if valid_grid is not None else np.ones(len(tu), bool)
    while end < len(speed) - 1 and speed[end] > thr:
        if not ok[end]:
            return None
        end += 1
    if end == len(speed) - 1 or end - on < 10:
        return None
    seg = mid[on: end + 1]
    chord = seg[-1] - seg[0]
    length = float(np.linalg.norm(chord))
    u = chord / length
    rel = seg - seg[0]
    dev = np.linalg.norm(rel - np.outer(rel @ u, u), axis=1)
    duration = tu[end] - tu[on]
    i_mga = on + int(np.argmax(ap[on: end + 1]))
    return {
        "duration_s": float(duration),
        "peak_speed_fraction": float((tu[peak] - tu[on]) / duration),
        "mga_fraction": float((tu[i_mga] - tu[on]) / duration),
        "mga_mm": float(ap[i_mga]),
        "path_curvature": float(dev.max() / length),
        "amplitude_mm": length,
        "peak_speed_mm_s": float(speed[peak]),
    }


def load_human_trials(path: Path | None = None) -> list[dict]:
    """Cleaned human trials: dicts with t_s, midpoint_mm, aperture_mm, object_mm, gap_s."""
    path = Path(path) if path is not None else human_tsv_path()
    d = np.genfromtxt(path, delimiter="\t", names=True)
    trials = []
    for tr in np.unique(d["trialN"]).astype(int):
        m = d["trialN"] == tr
        t_ms = d["time"][m]
        idx = np.stack([d["indexXraw"][m], d["indexYraw"][m], d["indexZraw"][m]], 1)
        th = np.stack([d["thumbXraw"][m], d["thumbYraw"][m], d["thumbZraw"][m]], 1)
        dt = np.diff(t_ms)
        med = float(np.median(dt))
        dt = np.where((dt > 3) & (dt < 70), dt, med)
        t = np.concatenate([[0.0], np.cumsum(dt)]) / 1000.0
        mid = (idx + th) / 2
        keep = d["fingersOccluded"][m] == 0
        keep[0] = False
        for _ in range(5):
            ii = np.nonzero(keep)[0]
            step = np.linalg.norm(np.diff(mid[ii], axis=0), axis=1) / np.diff(t[ii])
            bad = np.nonzero(step > 3000.0)[0]
            if len(bad) == 0:
                break
            keep[ii[bad + 1]] = False
        trials.append({"trial": int(tr), "t_s": t[keep], "midpoint_mm": mid[keep],
                       "aperture_mm": np.linalg.norm(idx - th, axis=1)[keep],
                       "object_mm": float(d["RelDepthObj"][m][0])})
    return trials


def gap_checker(t_valid: np.ndarray, max_gap_s: float = 0.10):
    """``valid(tu) -> bool array``: grid times with real samples at most ``max_gap_s`` apart around them."""
    def valid(tu: np.ndarray) -> np.ndarray:
        j = np.clip(np.searchsorted(t_valid, tu), 1, len(t_valid) - 1)
        return (t_valid[j] - t_valid[j - 1]) <= max_gap_s
    return valid


def human_statistics(path: Path | None = None) -> tuple[list[dict], list[int]]:
    """Per-trial statistics of the human data and the list of excluded trial numbers."""
    rows, excluded = [], []
    for tr in load_human_trials(path):
        st = reach_statistics(tr["t_s"], tr["midpoint_mm"], tr["aperture_mm"], gap_checker(tr["t_s"]))
        if st is None:
            excluded.append(tr["trial"])
        else:
            rows.append({"trial": tr["trial"], "object_mm": tr["object_mm"], **st})
    return rows, excluded


def generator_statistics(styles: list[UserStyle], n_per_style: int = 30, seed: int = 0) -> list[dict]:
    """The generator on the human task: reaches of 0.40-0.50 m toward 20/30/40 mm objects,
    sampled at 85 Hz for 3.5 s, through the same ``reach_statistics``."""
    rows = []
    rng = np.random.default_rng(seed)
    for style in styles:
        for _ in range(n_per_style):
            start = np.array([0.15, -0.17, 0.78])
            direction = np.array([1.0, rng.uniform(-0.4, 0.4), rng.uniform(-0.1, 0.3)])
            target = start + rng.uniform(0.40, 0.50) * direction / np.linalg.norm(direction)
            size = float(rng.choice([0.020, 0.030, 0.040]))
            goal = ReachGoal(target_m=target, grasp_type="wrap", part_size_m=size)
            sample = sample_reach(style, goal, start, rng)
            t = np.arange(0, 3.5, 1 / 85.0)
            traj = reach_trajectory(style, goal, start, sample, t)
            st = reach_statistics(t, traj["grip_center_m"] * 1000.0, traj["aperture_m"] * 1000.0)
            if st is not None:
                rows.append({"style": style.name, "object_mm": size * 1000, **st})
    return rows


def summarize(rows: list[dict], names=STAT_NAMES) -> dict[str, tuple[float, float]]:
    """Mean and standard deviation of each statistic."""
    return {k: (float(np.mean([r[k] for r in rows])), float(np.std([r[k] for r in rows]))) for k in names}


def comparison_table(human: dict, generated: dict) -> str:
    lines = [f"{'statistic':<22}{'human mean':>12}{'human sd':>10}{'gen mean':>11}{'gen sd':>9}{'|z|':>7}"]
    for k in human:
        hm, hs = human[k]
        gm, gs = generated[k]
        z = abs(gm - hm) / hs if hs > 0 else math.inf
        lines.append(f"{k:<22}{hm:>12.3f}{hs:>10.3f}{gm:>11.3f}{gs:>9.3f}{z:>7.2f}")
    return "\n".join(lines)
