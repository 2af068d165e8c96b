"""Evaluate an AffordanceNet checkpoint on rendered scenes it has never seen.

    python -m intent.evaluate_affordance --checkpoint DIR --scenes N --seed S [--json OUT]

Two splits of N scenes each (see ``intent.affordance_data``): ``val`` -- unseen seeds with the
training texture family -- and ``hard`` -- unseen seeds with the held-out texture family
(patterns and hues never used in training). Measures, per split:

* ``iou``: per-class intersection-over-union of the affordance labels, accumulated over all
  pixels of the split; ``miou`` is their mean over contain / wrap-grasp / handle-grasp;
* ``fw``: the weighted F-measure F^w_beta of Margolin et al. (CVPR 2014, "How to evaluate
  foreground maps?") with beta^2 = 1, as AffordanceNet (Do et al., ICRA 2018) reports it:
  per image and affordance class, on the binary predicted mask, for images whose ground
  truth holds that class, then averaged over those images;
* ``box``: precision / recall of the cup boxes at IoU >= 0.5 (greedy one-to-one matching by
  score, inclusive pixel boxes);
* ``ms_per_frame``: wall time of ``AffordanceNet.predict`` (network + grouping) per frame.

JSON (``--json OUT``): the val split in exactly the issue's layout
``{"iou": {...}, "miou": x, "fw": {...}, "box": {"precision": x, "recall": x}, "ms_per_frame": x}``
plus ``"hard": {same keys}`` and ``"meta": {...}`` (checkpoint, seeds, threads, counts).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage
from tqdm import tqdm

from intent.affordance_data import AffordanceDataConfig, load_or_render
from intent.affordance_net import AffordanceNet, assign_to_cups
from sim.cli import OneLineArgumentParser
from sim.labels import AFFORDANCE_NAMES

AFFORDANCE_CLASSES = AFFORDANCE_NAMES[1:]  # contain, wrap-grasp, handle-grasp


# ---------------------------------------------------------------- metrics
def confusion_matrix(gt: np.ndarray, pred: np.ndarray, n_classes: int = len(AFFORDANCE_NAMES)) -> np.ndarray:
    """(n, n) int64 counts, rows = ground truth, columns = prediction."""
    idx = gt.astype(np.int64).ravel() * n_classes + pred.astype(np.int64).ravel()
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def iou_from_confusion(conf: np.ndarray) -> np.ndarray:
    """Per-class IoU; NaN for a class absent from both ground truth and prediction."""
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def _matlab_gaussian(size: int = 7, sigma: float = 5.0) -> np.ndarray:
    """MATLAB's fspecial('gaussian', size, sigma)."""
    r = (size - 1) / 2
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    k = np.exp(-(x * x + y * y) / (2 * sigma * sigma))
    return k / k.sum()


_WFB_KERNEL = _matlab_gaussian()


def weighted_f_measure(fg: np.ndarray, gt: np.ndarray, beta2: float = 1.0) -> float:
    """F^w_beta of Margolin, Zelnik-Manor & Tal (CVPR 2014), a port of their WFb.m.

    fg: foreground map in [0, 1] (here a binary predicted mask); gt: binary ground truth with
    at least one foreground pixel. Errors next to the ground truth count less
    (Gaussian-smoothed dependency), errors far from it count more (distance weighting)."""
    gt = np.asarray(gt, bool)
    fg = np.asarray(fg, np.float64)
    if fg.shape != gt.shape:
        raise ValueError(f"fg {fg.shape} and gt {gt.shape} differ in shape")
    if not gt.any():
        raise ValueError("weighted F-measure is undefined for an empty ground truth")
    if fg.min() < 0 or fg.max() > 1:
        raise ValueError("fg must lie in [0, 1]")
    dgt = gt.astype(np.float64)
    e = np.abs(fg - dgt)
    # bwdist(GT): distance from each pixel to the nearest GT pixel, and that pixel's index
    dst, (iy, ix) = ndimage.distance_transform_edt(~gt, return_indices=True)
    et = e.copy()
    et[~gt] = et[iy[~gt], ix[~gt]]  # "to deal correctly with the edges of the foreground region"
    ea = ndimage.correlate(et, _WFB_KERNEL, mode="constant", cval=0.0)  # imfilter: zero padding
    min_e_ea = e.copy()
    sel = gt & (ea < e)
    min_e_ea[sel] = ea[sel]
    b = np.ones_like(dgt)
    b[~gt] = 2 - np.exp(math.log(1 - 0.5) / 5 * dst[~gt])
    ew = min_e_ea * b
    tpw = dgt.sum() - ew[gt].sum()
    fpw = ew[~gt].sum()
    eps = np.finfo(np.float64).eps
    r = 1 - ew[gt].mean()
    prec = tpw / (eps + tpw + fpw)
    return float((1 + beta2) * r * prec / (eps + r + beta2 * prec))


def match_boxes(pred: np.ndarray, scores: np.ndarray, gt: np.ndarray, iou_threshold: float = 0.5) -> int:
    """Number of true positives: predictions (best score first) matched one-to-one to an
    unmatched ground-truth box with IoU >= threshold. gt rows of -1 (unseen cups) are ignored."""
    return int((assign_to_cups(pred, scores, gt, iou_threshold) >= 0).sum())


class AffordanceMetrics:
    """Accumulates the per-split measures over frames."""

    def __init__(self) -> None:
        self.conf = np.zeros((len(AFFORDANCE_NAMES),) * 2, np.int64)
        self.fw: dict[str, list[float]] = {name: [] for name in AFFORDANCE_CLASSES}
        self.tp = self.n_pred = self.n_gt = 0
        self.frame_s: list[float] = []
        self.empty_frames = self.empty_frames_with_boxes = 0

    def add(self, gt_affordance: np.ndarray, gt_boxes: np.ndarray, pred: dict, frame_s: float | None = None) -> None:
        self.conf += confusion_matrix(gt_affordance, pred["affordance"])
        for c, name in enumerate(AFFORDANCE_CLASSES, start=1):
            g = gt_affordance == c
            if g.any():
                self.fw[name].append(weighted_f_measure((pred["affordance"] == c).astype(np.float64), g))
        gt_boxes = np.asarray(gt_boxes).reshape(-1, 4)
        n_gt = int((gt_boxes[:, 0] >= 0).sum())
        self.tp += match_boxes(pred["cup_bboxes_px"], pred["scores"], gt_boxes)
        self.n_pred += len(pred["cup_bboxes_px"])
        self.n_gt += n_gt
        if n_gt == 0:
            self.empty_frames += 1
            self.empty_frames_with_boxes += int(len(pred["cup_bboxes_px"]) > 0)
        if frame_s is not None:
            self.frame_s.append(frame_s)

    def summary(self) -> dict:
        iou = iou_from_confusion(self.conf)
        out = {
            "iou": {name: float(iou[c]) for c, name in enumerate(AFFORDANCE_CLASSES, start=1)},
            "miou": float(np.nanmean(iou[1:])),
            "fw": {name: (float(np.mean(v)) if v else float("nan")) for name, v in self.fw.items()},
            "box": {
                "precision": self.tp / self.n_pred if self.n_pred else (1.0 if self.n_gt == 0 else 0.0),
                "recall": self.tp / self.n_gt if self.n_gt else 1.0,
            },
        }
        if self.frame_s:
            out["ms_per_frame"] = float(np.mean(self.frame_s) * 1000)
        out["counts"] = {
            "frames": int(len(self.frame_s)) if self.frame_s else None,
            "gt_boxes": self.n_gt, "pred_boxes": self.n_pred, "true_positives": self.tp,
            "background_iou": float(iou[0]),
            "empty_table_frames": self.empty_frames,
            "empty_table_frames_with_boxes": self.empty_frames_with_boxes,
        }
        return out


def evaluate_model(model: AffordanceNet, data: dict[str, np.ndarray], progress: bool = True, desc: str = "eval") -> dict:
    """Run ``model.predict`` on every frame of a rendered split and summarise."""
    metrics = AffordanceMetrics()
    use_depth = model.config.use_depth
    for i in tqdm(range(len(data["rgb"])), desc=desc, disable=not progress, unit="frame"):
        depth_m = data["depth_mm"][i].astype(np.float32) / 1000.0 if use_depth else None
        t0 = time.perf_counter()
        pred = model.predict(data["rgb"][i], depth_m)
        dt = time.perf_counter() - t0
        metrics.add(data["affordance"][i], data["cup_bboxes_px"][i], pred, dt)
    return metrics.summary()


# ---------------------------------------------------------------- CLI
@dataclass
class EvaluateAffordanceConfig:
    checkpoint: Path
    scenes: int
    seed: int
    json: Path | None = None
    threads: int = 1  # torch threads for inference (the robot loop runs on one core)
    bf16: str | None = None  # override the checkpoint's bf16_inference ("auto" | "on" | "off")
    cache_dir: Path | None = Path("data/affordance")


def parse_args(argv: list[str] | None = None) -> EvaluateAffordanceConfig:
    ap = OneLineArgumentParser(prog="python -m intent.evaluate_affordance", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True, help="directory with config.json + model.safetensors")
    ap.add_argument("--scenes", type=int, required=True, help="scenes per split (val and hard)")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--json", type=Path, default=None, help="write the metrics here")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--bf16", choices=("auto", "on", "off"), default=None,
                    help="bfloat16 inference (default: the checkpoint's bf16_inference)")
    ap.add_argument("--cache-dir", type=Path, default=Path("data/affordance"),
                    help="where rendered splits are cached ('' = do not cache)")
    ns = ap.parse_args(argv)
    if ns.scenes < 1:
        ap.error(f"--scenes must be >= 1, got {ns.scenes}")
    if ns.threads < 1:
        ap.error(f"--threads must be >= 1, got {ns.threads}")
    cache = ns.cache_dir if str(ns.cache_dir) not in ("", ".") else None
    return EvaluateAffordanceConfig(ns.checkpoint, ns.scenes, ns.seed, ns.json, ns.threads, ns.bf16, cache)


def _fmt(summary: dict) -> str:
    iou, fw, box = summary["iou"], summary["fw"], summary["box"]
    return (f"IoU contain {iou['contain']:.3f} wrap {iou['wrap-grasp']:.3f} handle {iou['handle-grasp']:.3f} "
            f"| mIoU {summary['miou']:.3f} | Fw contain {fw['contain']:.3f} wrap {fw['wrap-grasp']:.3f} "
            f"handle {fw['handle-grasp']:.3f} | box P {box['precision']:.3f} R {box['recall']:.3f}"
            + (f" | {summary['ms_per_frame']:.2f} ms/frame" if "ms_per_frame" in summary else ""))


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    torch.set_num_threads(cfg.threads)
    try:
        model = AffordanceNet.from_pretrained(cfg.checkpoint)
    except (FileNotFoundError, ValueError) as exc:
        sys.stderr.write(f"python -m intent.evaluate_affordance: error: {exc}\n")
        return 2
    if cfg.bf16 is not None:
        model.config.bf16_inference = cfg.bf16
    results = {}
    for split in ("val", "hard"):
        data_cfg = AffordanceDataConfig(scenes=cfg.scenes, seed=cfg.seed, split=split,
                                        image_width=model.config.image_width,
                                        image_height=model.config.image_height)
        data = load_or_render(data_cfg, cfg.cache_dir)
        results[split] = evaluate_model(model, data, desc=f"eval {split}")
        print(f"{split:>4}: {_fmt(results[split])}")
    out = dict(results["val"])
    out["hard"] = results["hard"]
    out["meta"] = {
        "checkpoint": str(cfg.checkpoint), "scenes_per_split": cfg.scenes, "seed": cfg.seed,
        "torch_threads": cfg.threads, "bf16_inference": model.uses_bf16(), "splits": {"top level": "val (unseen seeds, training textures)",
                                                 "hard": "unseen seeds, held-out texture family"},
        "command": "python -m intent.evaluate_affordance " + " ".join(sys.argv[1:] if argv is None else argv),
        "config": {k: str(v) for k, v in asdict(cfg).items()},
    }
    if cfg.json is not None:
        cfg.json.parent.mkdir(parents=True, exist_ok=True)
        cfg.json.write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {cfg.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
