"""Scoring intent estimates as the paper does (Table 1), shared by every evaluation.

For each trial the first k = 1..15 hand frames are read; the cup whose probability exceeds
``th_target`` is the declared target. For th_target in {0.6, 0.8} and every k: precision =
correct declarations / declarations, recall = correct declarations / trials, f = 2PR / (P + R)
(0 when nothing is correct). ``evaluate_model`` scores an IEN on a folder's trials
(``intent.evaluate``'s plain run); ``intent.evaluate_estimator`` scores any estimator.
"""

from __future__ import annotations

import numpy as np
import torch

from intent.data import Trial, trial_hand_inputs
from intent.ien import IEN, cup_probabilities, scene_inputs

TH_TARGETS = (0.6, 0.8)
N_EVAL_FRAMES = 15
TABLE_FRAMES = (2, 4, 6, 8, 10, 12)


# ----------------------------------------------------------------------------- metrics
def prf(declared: np.ndarray, targets: np.ndarray) -> tuple[float, float, float]:
    """declared (n_trials,) cup index or -1 (no declaration); targets (n_trials,)."""
    n_decl = int((declared >= 0).sum())
    correct = int(((declared >= 0) & (declared == targets)).sum())
    precision = correct / n_decl if n_decl else 0.0
    recall = correct / len(targets) if len(targets) else 0.0
    f = 2 * precision * recall / (precision + recall) if correct else 0.0
    return f, precision, recall


def declare(probs: np.ndarray, th_target: float) -> np.ndarray:
    """probs (..., N) -> index of the cup with probability > th_target, else -1."""
    best = probs.argmax(-1)
    return np.where(np.take_along_axis(probs, best[..., None], -1)[..., 0] > th_target, best, -1)


def curves(declared: dict[str, np.ndarray], targets: np.ndarray) -> dict:
    """declared[th] (n_trials, K) -> {th: {"f": [K], "precision": [K], "recall": [K]}}."""
    out = {}
    for th, d in declared.items():
        rows = [prf(d[:, k], targets) for k in range(d.shape[1])]
        out[th] = {"f": [r[0] for r in rows], "precision": [r[1] for r in rows],
                   "recall": [r[2] for r in rows]}
    return out


def box_iou(a, b) -> float:
    ax0, ay0, ax1, ay1 = a
    bx0, by0, bx1, by1 = b
    iw = min(ax1, bx1) - max(ax0, bx0) + 1
    ih = min(ay1, by1) - max(ay0, by0) + 1
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / ((ax1 - ax0 + 1) * (ay1 - ay0 + 1) + (bx1 - bx0 + 1) * (by1 - by0 + 1) - inter)


def match_boxes(pred_boxes: np.ndarray, gt_boxes: np.ndarray, min_iou: float = 0.5) -> np.ndarray:
    """For each predicted box, the index of the ground-truth cup it is (IoU >= min_iou,
    greedy by IoU), else -1."""
    pairs = sorted(((box_iou(p, g), i, j) for i, p in enumerate(pred_boxes)
                    for j, g in enumerate(gt_boxes) if g[0] >= 0 and p[0] >= 0), reverse=True)
    out = -np.ones(len(pred_boxes), dtype=np.int64)
    used = set()
    for iou, i, j in pairs:
        if iou < min_iou:
            break
        if out[i] < 0 and j not in used:
            out[i] = j
            used.add(j)
    return out



# ----------------------------------------------------------------------------- the IEN on recorded trials

def affordance_scene(trial: Trial, affordance: str, aff_net) -> tuple[np.ndarray, np.ndarray]:
    """(affordance labels, cup boxes) the IEN sees: ground truth, or AffordanceNet's."""
    return perceived_scene(trial.name, trial.affordance, trial.cup_bboxes_px, trial.robot_rgb, trial.robot_depth_mm,
                           affordance, aff_net)


def perceived_scene(name: str, labels: np.ndarray, boxes: np.ndarray, robot_rgb: np.ndarray | None,
                    robot_depth_mm: np.ndarray | None, affordance: str, aff_net) -> tuple[np.ndarray, np.ndarray]:
    """A recorded trial's (labels, boxes) as the robot perceives them: with ``affordance``
    "oracle" the recorded ground truth, else the AffordanceNet's on the recorded robot view."""
    if affordance == "oracle":
        return labels, boxes
    if robot_rgb is None:
        raise ValueError(f"trial {name} has no robot_rgb for the learned affordances")
    depth_m = None
    if bool(getattr(getattr(aff_net, "config", None), "use_depth", False)):
        if robot_depth_mm is None:
            raise ValueError(f"trial {name} has no robot_depth_mm for the affordance net")
        depth_m = robot_depth_mm.astype(np.float32) / 1000.0
    pred = aff_net.predict(robot_rgb, depth_m)
    if isinstance(pred, dict):
        labels, boxes = pred["affordance"], pred["cup_bboxes_px"]
    else:
        labels, boxes = pred[0], pred[1]
    return np.asarray(labels), np.asarray(boxes, dtype=np.int64).reshape(-1, 4)


@torch.no_grad()
def trial_probabilities(model: IEN, trial: Trial, affordance_labels: np.ndarray,
                        boxes: np.ndarray, n_frames: int = N_EVAL_FRAMES) -> np.ndarray:
    """Cup probabilities after the first k = 1..n_frames frames: (n_frames, n_boxes)."""
    if len(boxes) == 0:
        return np.zeros((n_frames, 0))
    k = min(n_frames, trial.n_frames)
    hand = trial_hand_inputs(trial, model.config, 0, k)[None]
    scene = scene_inputs(affordance_labels, boxes, model.config)[None]
    logits, _ = model(hand, scene)
    probs = cup_probabilities(model.heatmap(logits[0]), boxes)
    if k < n_frames:  # a short trial: its last estimate holds
        probs = np.concatenate([probs, np.repeat(probs[-1:], n_frames - k, 0)])
    return probs


def _argmax_gt(row: dict, k: int, trial: Trial, affordance: str) -> int:
    probs = row["probabilities"][k]
    if not probs:
        return -1
    return int(row["box_to_cup"][int(np.argmax(probs))])


def evaluate_model(model: IEN, trials: list[Trial], affordance: str = "oracle", aff_net=None,
                   baseline=None,
                   n_frames: int = N_EVAL_FRAMES) -> dict:
    """``baseline``: an ``intent.evaluate.SceneOnlyBaseline`` scored beside the model, or None."""
    cfg = model.config
    targets = np.array([t.target_index for t in trials])
    declared = {f"{th}": np.full((len(trials), n_frames), -1) for th in TH_TARGETS}
    base_declared = {f"{th}": np.full((len(trials), n_frames), -1) for th in TH_TARGETS}
    per_trial, base_top1 = [], []
    for i, tr in enumerate(trials):
        labels, boxes = affordance_scene(tr, affordance, aff_net)
        probs = trial_probabilities(model, tr, labels, boxes, n_frames)
        to_gt = (np.arange(len(boxes)) if affordance == "oracle"
                 else match_boxes(boxes, tr.cup_bboxes_px))
        row = {"trial": tr.name, "target_index": tr.target_index, "n_cups": tr.n_cups,
               "grasp_type": tr.grasp_type, "probabilities": probs.round(4).tolist(),
               "declared": {}}
        for th in TH_TARGETS:
            d = np.full(n_frames, -1)
            if len(boxes):
                # map declared boxes to real cups; a box that is no real cup is wrong (-2)
                raw = declare(probs, th)
                mapped = to_gt[np.maximum(raw, 0)]
                d = np.where(raw >= 0, np.where(mapped >= 0, mapped, -2), -1)
            declared[f"{th}"][i] = d
            row["declared"][f"{th}"] = d.tolist()
        row["box_to_cup"] = to_gt.tolist()
        if baseline is not None and len(boxes):
            bp = baseline.probabilities(labels, boxes, cfg.input.robot_width, cfg.input.robot_height)
            base_top1.append(int(to_gt[int(bp.argmax())]) == tr.target_index)
            for th in TH_TARGETS:
                d = int(declare(bp, th))
                d = (int(to_gt[d]) if to_gt[d] >= 0 else -2) if d >= 0 else -1
                base_declared[f"{th}"][i] = d
        per_trial.append(row)
    # -2 (a wrong box) is a declaration: count it as one in precision
    result = {"case": cfg.case, "affordance": affordance, "n_trials": len(trials),
              "frames": list(range(1, n_frames + 1)),
              "th_target": curves({k: np.where(v == -2, 10 ** 6, v)
                                   for k, v in declared.items()}, targets),
              "per_trial": per_trial}
    # top-1: the most probable cup is the target (no threshold), per frame
    top1 = [float(np.mean([(_argmax_gt(row, k, tr, affordance) == tr.target_index)
                           for row, tr in zip(per_trial, trials)])) for k in range(n_frames)]
    result["top1"] = top1
    chance = float(np.mean([1.0 / max(t.n_cups, 1) for t in trials]))
    result["baselines"] = {"chance": {"f": chance, "precision": chance, "recall": chance,
                                      "definition": "always names a uniformly random cup"}}
    result["baselines"]["chance"]["top1"] = chance
    if baseline is not None:
        result["baselines"]["scene_only_top1"] = float(np.mean(base_top1))
        result["baselines"]["scene_only"] = {
            th: {k: v[0] for k, v in c.items()} for th, c in curves(
                {k: np.where(v == -2, 10 ** 6, v) for k, v in base_declared.items()},
                targets).items()}
    return result
