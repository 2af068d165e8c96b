"""Calibrate the motion estimator (and its fusion with the IEN) on simulated people.

    python -m intent.motion_calibrate --data DIR --out checkpoints/motion
        [--ien-checkpoint checkpoints/depth-ao --fusion-out checkpoints/fusion] [--trials N]

A recipe, top to bottom, on recordings of people drawn from the population prior
(``sim.record --population``), never on a user that is reported as unseen:
1. the hand track of every trial (``sim.hand_track``, no ground truth read);
2. the tracker's calibration: how far the track point drifts against the grip per frame, and
   its offset from the grip at the reach's end (medians over trials; here, and only here, the
   recordings' grip path is read);
3. the path model's noise: the (noise_m, noise_fraction) pair with the highest mean f-value
   (th_target 0.6) over frames 4..12, what the robot commits on;
4. with ``--ien-checkpoint``: the IEN's probabilities on the same trials and the fusion's
   weights (``intent.fusion``), chosen the same way (ties: the higher mean log-probability of
   the target over frames 1..15).
The folders get ``config.json`` with the model, the data, the command and the metrics.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from intent.data import dataset_info, trial_files
from intent.motion import (
    HMDGeometry,
    MotionEstimator,
    MotionModelConfig,
    cup_grasp_points_camera_m,
    save_motion_config,
)
from sim.cli import OneLineArgumentParser, fail
from sim.hand_track import grip_path_camera_m, track_depth
from sim.recording import RecordingError, load_trial

N_FRAMES = 15
NOISE_GRID = list(itertools.product((0.001, 0.0015, 0.002, 0.003, 0.005), (0.01, 0.015, 0.02, 0.03, 0.05)))
FUSION_GRID = list(itertools.product((0.0, 0.25, 0.5, 0.75, 1.0, 1.5), (0.0, 0.25, 0.5, 0.75, 1.0, 1.5)))


@dataclass
class CalibrateConfig:
    data: str
    out: str
    ien_checkpoint: str = ""
    fusion_out: str = ""
    trials: int = 0  # 0: all


def parse_args(argv=None) -> CalibrateConfig:
    p = OneLineArgumentParser(prog="python -m intent.motion_calibrate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="recordings of simulated people (sim.record --population)")
    p.add_argument("--out", required=True, help="the motion model folder to write")
    p.add_argument("--ien-checkpoint", default="", help="also fit the fusion with this IEN")
    p.add_argument("--fusion-out", default="", help="the fusion folder to write (with --ien-checkpoint)")
    p.add_argument("--trials", type=int, default=0, help="use the first N trials (0: all)")
    cfg = CalibrateConfig(**vars(p.parse_args(argv)))
    if bool(cfg.ien_checkpoint) != bool(cfg.fusion_out):
        p.error("--ien-checkpoint and --fusion-out go together")
    return cfg


def read_reaches(cfg: CalibrateConfig) -> list[dict]:
    files = trial_files(cfg.data)[: cfg.trials or None]
    out = []
    for f in files:
        tr = load_trial(f)
        track = track_depth(tr["hand_depth_mm"])
        out.append({"file": f, "trial": tr, "hand_m": track["hand_m"], "valid": track["valid"],
                    "grip_m": grip_path_camera_m(tr),
                    "points_m": cup_grasp_points_camera_m(tr["affordance"], tr["cup_bboxes_px"],
                                                          tr["robot_depth_mm"], tr["robot_intrinsics"]),
                    "target": int(tr["target_index"])})
    return out


def tracker_calibration(reaches: list[dict]) -> tuple[tuple, tuple]:
    """Median per-frame drift of the track against the grip, and the offset at the reach's end."""
    drift = np.nanmedian([(r["hand_m"] - r["hand_m"][0]) - (r["grip_m"] - r["grip_m"][0]) for r in reaches], 0)
    end = np.nanmedian([r["hand_m"][-1] - r["grip_m"][-1] for r in reaches], 0)
    return tuple(tuple(round(float(v), 5) for v in row) for row in drift), tuple(round(float(v), 5) for v in end)


def motion_probabilities(config: MotionModelConfig, reach: dict, geometry: HMDGeometry) -> np.ndarray:
    """(N_FRAMES, n_cups) the motion estimator's probabilities on a tracked reach (its own
    per-frame step, on the track made once)."""
    estimator = MotionEstimator(config, geometry=geometry)
    estimator.reset_cups(reach["points_m"])
    return np.array([estimator.observe(reach["hand_m"][k], bool(reach["valid"][k])) for k in range(N_FRAMES)])


def mean_log_target(probs: list[np.ndarray], reaches: list[dict]) -> float:
    return float(np.mean([np.log(np.maximum(p[:, r["target"]], 1e-6)).mean() for p, r in zip(probs, reaches)]))


def f_at(probs: list[np.ndarray], reaches: list[dict], frame: int, th_target: float = 0.6) -> float:
    best = np.array([int(np.argmax(p[frame - 1])) for p in probs])
    conf = np.array([float(np.max(p[frame - 1])) > th_target for p in probs])
    correct = int(((best == [r["target"] for r in reaches]) & conf).sum())
    return 2 * correct / (conf.sum() + len(reaches))


def ien_probabilities(checkpoint: str, reaches: list[dict]) -> list[np.ndarray]:
    from intent.data import load_trials
    from intent.ien import IEN
    from intent.scoring import trial_probabilities

    model = IEN.from_pretrained(checkpoint)
    trials = load_trials(Path(reaches[0]["file"]).parent, model.config)
    by_name = {Path(t.name).stem: t for t in trials}
    return [trial_probabilities(model, by_name[Path(r["file"]).stem], by_name[Path(r["file"]).stem].affordance,
                                by_name[Path(r["file"]).stem].cup_bboxes_px, N_FRAMES) for r in reaches]


def main(argv=None) -> None:
    cfg = parse_args(argv)
    try:
        reaches = read_reaches(cfg)
    except (RecordingError, ValueError, OSError) as e:
        raise SystemExit(fail("python -m intent.motion_calibrate", e)) from None
    print(f"{len(reaches)} reaches tracked", file=sys.stderr)

    drift, offset = tracker_calibration(reaches)
    model = replace(MotionModelConfig(), track_drift_m=drift, track_offset_m=offset)

    geometry, scores = HMDGeometry(), {}
    for noise_m, noise_fraction in NOISE_GRID:
        probs = [motion_probabilities(replace(model, noise_m=noise_m, noise_fraction=noise_fraction), r, geometry)
                 for r in reaches]
        scores[(noise_m, noise_fraction)] = float(np.mean([f_at(probs, reaches, k) for k in range(4, 13)]))
    noise_m, noise_fraction = max(scores, key=scores.get)
    model = replace(model, noise_m=noise_m, noise_fraction=noise_fraction)
    motion = [motion_probabilities(model, r, geometry) for r in reaches]
    metrics = {"mean_f_th0.6_frames_4_12": scores[(noise_m, noise_fraction)],
               "f_th0.6": {str(k): f_at(motion, reaches, k) for k in (2, 4, 6, 8, 10, 12)},
               "noise_grid": {f"{a},{b}": round(v, 4) for (a, b), v in scores.items()}}
    command = "python -m intent.motion_calibrate " + " ".join(sys.argv[1:] if argv is None else argv)
    # what the data is (its seed and recorder flags; the command names its folder), not where it lay
    info = dataset_info(cfg.data)
    data = {"trials": len(reaches), "n_trials": info["n_trials"], "seed": info.get("seed"),
            "config": {k: v for k, v in info.get("config", {}).items() if k != "out"}}
    save_motion_config(cfg.out, model, data=data, command=command, metrics=metrics)
    print(f"motion model -> {cfg.out}: noise {noise_m} m + {noise_fraction} x moved, "
          f"f(th 0.6) at frame 8 {metrics['f_th0.6']['8']:.3f} on its own calibration reaches", file=sys.stderr)

    if cfg.ien_checkpoint:
        from intent.fusion import fuse, save_fusion_config

        ien = ien_probabilities(cfg.ien_checkpoint, reaches)
        fused = {}
        for w in FUSION_GRID:
            probs = [fuse(m, i, *w) for m, i in zip(motion, ien)]
            fused[w] = (round(float(np.mean([f_at(probs, reaches, k) for k in range(4, 13)])), 6),
                        mean_log_target(probs, reaches))
        weights = max(fused, key=fused.get)
        probs = [fuse(m, i, *weights) for m, i in zip(motion, ien)]
        save_fusion_config(cfg.fusion_out, motion_weight=weights[0], ien_weight=weights[1],
                           ien_checkpoint=cfg.ien_checkpoint, motion_checkpoint=cfg.out, data=data, command=command,
                           metrics={"mean_f_th0.6_frames_4_12": fused[weights][0], "mean_log_p_target": fused[weights][1],
                                    "f_th0.6": {str(k): f_at(probs, reaches, k) for k in (2, 4, 6, 8, 10, 12)},
                                    "ien_f_th0.6": {str(k): f_at(ien, reaches, k) for k in (2, 4, 6, 8, 10, 12)}})
        print(f"fusion -> {cfg.fusion_out}: motion^{weights[0]} x IEN^{weights[1]}", file=sys.stderr)


if __name__ == "__main__":
    main()
