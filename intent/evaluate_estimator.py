"""Any intent estimator scored as the paper's Table 1 (``python -m intent.evaluate --estimator NAME``).

Each recorded trial is replayed as the robot would: ``reset`` with the perception of its scene
(ground-truth or the AffordanceNet's labels and boxes, the robot camera's depth and intrinsics),
then ``step`` on hand frames 1..15 in order; the probabilities after frame k are scored at k
(``intent.scoring``: the same f / precision / recall / top-1 keys as the IEN's evaluation).
An estimator that reads gaze (``gaze``, ``gaze-fusion``) gets with frame k the recording's gaze
samples that had arrived by frame k's time (``intent.gaze.gaze_for_frame``).

``--adapt-first K`` (motion and fusion with an operator adapter): the folder is one operator's
session; each of the first K trials is scored as met, then stepped to its last frame and learnt
from (``confirmed(target)``), the rest are the test. A learning curve gives f (th 0.6) at frame 8
on the test trials after 0, 5, 10, 20, ... of the K reaches.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from intent.data import trial_files
from intent.estimators import Perception, check_probabilities
from intent.gaze import step_kwargs
from intent.scoring import N_EVAL_FRAMES, TH_TARGETS, curves, declare, match_boxes, perceived_scene

CURVE_FRAME = 8


def load_recordings(data: str | Path) -> list[dict]:
    """The folder's trials (``sim.recording.load_trial``, validated), each with its file name."""
    from sim.recording import load_trial

    out = []
    for path in trial_files(data):
        trial = load_trial(path)
        trial["name"] = Path(path).name
        out.append(trial)
    return out


def scene_of(trial: dict, affordance: str, aff_net) -> tuple[np.ndarray, np.ndarray]:
    """(labels, cup boxes) the robot perceives: the recording's, or the AffordanceNet's."""
    return perceived_scene(trial["name"], trial["affordance"], np.asarray(trial["cup_bboxes_px"]).reshape(-1, 4),
                           trial["robot_rgb"], trial["robot_depth_mm"], affordance, aff_net)


def perception_of(trial: dict, labels: np.ndarray, boxes: np.ndarray, index: int) -> Perception:
    """What ``reset`` receives for a recorded trial (cups seen: the boxes found)."""
    seen = tuple(np.zeros(3) if b[0] >= 0 else None for b in boxes)
    return Perception(labels, boxes, seen, np.zeros(2), seed=(0, index),
                      robot_depth_mm=trial["robot_depth_mm"], robot_intrinsics=trial["robot_intrinsics"])


def frame_of(trial: dict, k: int, modality: str) -> np.ndarray:
    return trial["hand_depth_mm" if modality == "depth" else "hand_rgb"][k]


def step_frame(estimator, trial: dict, k: int):
    """``estimator.step`` on hand frame k, with the gaze that had arrived by then for one that reads gaze."""
    frame = frame_of(trial, k, getattr(estimator, "modality", "depth"))
    return estimator.step(frame, **step_kwargs(estimator, trial.get("gaze"), trial["t_s"], k))


def run_trial(estimator, trial: dict, labels, boxes, index: int, n_frames: int) -> np.ndarray:
    """(n_frames, n_boxes) the estimator's probabilities after frames 1..n_frames (a short trial's
    last estimate holds)."""
    estimator.reset(perception_of(trial, labels, boxes, index))
    k_max = min(n_frames, len(trial["t_s"]))
    probs = [check_probabilities(step_frame(estimator, trial, k), len(boxes)) for k in range(k_max)]
    probs += [probs[-1]] * (n_frames - k_max)
    return np.array(probs).reshape(n_frames, len(boxes))


def finish_reach(estimator, trial: dict, start: int, target_box: int) -> None:
    """Step the rest of a reach's frames, then confirm its target (the operator's answer)."""
    for k in range(start, len(trial["t_s"])):
        step_frame(estimator, trial, k)
    estimator.confirmed(target_box)


def score(rows: list[dict], trials: list[dict], n_frames: int) -> dict:
    """The scoring keys of ``intent.scoring.evaluate_model`` from per-trial rows."""
    targets = np.array([int(t["target_index"]) for t in trials])
    declared = {f"{th}": np.array([r["declared"][f"{th}"] for r in rows]).reshape(len(rows), n_frames)
                for th in TH_TARGETS}
    top1 = [float(np.mean([r["top1_cup"][k] == int(t["target_index"]) for r, t in zip(rows, trials)]))
            for k in range(n_frames)] if rows else [0.0] * n_frames
    chance = float(np.mean([1.0 / max(int((t["cup_bboxes_px"][:, 0] >= 0).sum()), 1) for t in trials]))
    return {"n_trials": len(trials), "frames": list(range(1, n_frames + 1)),
            "th_target": curves({k: np.where(v == -2, 10 ** 6, v) for k, v in declared.items()}, targets),
            "top1": top1, "per_trial": rows,
            "baselines": {"chance": {"f": chance, "precision": chance, "recall": chance, "top1": chance,
                                     "definition": "always names a uniformly random cup"}}}


def trial_row(trial: dict, probs: np.ndarray, to_gt: np.ndarray) -> dict:
    row = {"trial": trial["name"], "target_index": int(trial["target_index"]),
           "n_cups": int((trial["cup_bboxes_px"][:, 0] >= 0).sum()), "grasp_type": trial["grasp_type"],
           "probabilities": probs.round(4).tolist(), "declared": {}, "box_to_cup": to_gt.tolist(),
           "top1_cup": [int(to_gt[int(np.argmax(p))]) if len(p) and p.max() > 0 else -1 for p in probs]}
    for th in TH_TARGETS:
        raw = declare(probs, th) if probs.shape[1] else np.full(len(probs), -1)
        mapped = to_gt[np.maximum(raw, 0)] if len(to_gt) else raw
        row["declared"][f"{th}"] = np.where(raw >= 0, np.where(mapped >= 0, mapped, -2), -1).tolist()
    return row


def evaluate_estimator(estimator, trials: list[dict], name: str, affordance: str = "oracle", aff_net=None,
                       n_frames: int = N_EVAL_FRAMES, first_index: int = 0) -> dict:
    """The Table 1 keys for ``estimator`` on ``trials`` (module doc); ``case`` is ``name``."""
    rows = []
    for i, trial in enumerate(trials):
        labels, boxes = scene_of(trial, affordance, aff_net)
        to_gt = np.arange(len(boxes)) if affordance == "oracle" else match_boxes(boxes, trial["cup_bboxes_px"])
        rows.append(trial_row(trial, run_trial(estimator, trial, labels, boxes, first_index + i, n_frames), to_gt))
    return {"case": name, "affordance": affordance, **score(rows, trials, n_frames)}


def evaluate_adaptive_estimator(estimator, trials: list[dict], name: str, adapt_first: int,
                                affordance: str = "oracle", aff_net=None) -> dict:
    """``--adapt-first K`` for an estimator with an operator adapter (``estimator.motion.operator``
    or ``estimator.operator``): the module doc's protocol."""
    from intent.evaluate_adapt import curve_points, single_operator

    motion = getattr(estimator, "motion", estimator)
    adapter = getattr(motion, "operator", None)
    if adapter is None:
        raise ValueError(f"--adapt-first: estimator {name} does not adapt (give --adapt, with motion or fusion)")
    if adapt_first >= len(trials):
        raise ValueError(f"--adapt-first {adapt_first} leaves no test trial: the folder has {len(trials)} trial(s)")
    operator = single_operator([t["user_style"] for t in trials])
    if adapter.operator not in (None, operator):
        raise ValueError(f"the adaptation state belongs to operator {adapter.operator!r}, these trials to {operator!r}")
    adapter.operator = operator
    learn, test = trials[:adapt_first], trials[adapt_first:]
    points, curve, online = set(curve_points(adapt_first)), [], []
    for i, trial in enumerate(learn):
        if i in points:
            curve.append({"adaptation_reaches": i, "f_frame8": _f8(estimator, test, name, affordance, aff_net, adapt_first)})
        labels, boxes = scene_of(trial, affordance, aff_net)
        to_gt = np.arange(len(boxes)) if affordance == "oracle" else match_boxes(boxes, trial["cup_bboxes_px"])
        probs = run_trial(estimator, trial, labels, boxes, i, N_EVAL_FRAMES)
        online.append(trial_row(trial, probs, to_gt))
        rows = np.flatnonzero(to_gt == int(trial["target_index"]))
        if len(rows):
            finish_reach(estimator, trial, min(N_EVAL_FRAMES, len(trial["t_s"])), int(rows[0]))
    result = evaluate_estimator(estimator, test, name, affordance, aff_net, first_index=adapt_first)
    curve.append({"adaptation_reaches": adapt_first, "f_frame8": result["th_target"]["0.6"]["f"][CURVE_FRAME - 1]})
    upd = adapter.update_s
    result["adaptation"] = {
        "operator": operator, "adapt_first": adapt_first, "n_test": len(test), "reaches_learnt": adapter.n_reaches,
        "learning_curve": curve, "online": score(online, learn, N_EVAL_FRAMES)["th_target"] if online else {},
        "update_s": {"median": float(np.median(upd)) if upd else 0.0, "max": float(max(upd)) if upd else 0.0}}
    return result


def _f8(estimator, test, name, affordance, aff_net, first_index) -> float:
    r = evaluate_estimator(estimator, test, name, affordance, aff_net, first_index=first_index)
    return float(r["th_target"]["0.6"]["f"][CURVE_FRAME - 1])
