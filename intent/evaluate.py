"""The paper's Table 1 evaluation of trained IENs.

    python -m intent.evaluate --checkpoint DIR [DIR ...] --data DIR [--json OUT] [--table]
                              [--plot OUT.png] [--affordance learned|oracle]
                              [--adapt-first K [--adapt-state DIR] [--save-adapt-state DIR]]

For each test trial the first k = 1..15 hand frames are fed to the IEN; the cup whose
probability (heatmap mass in its box, normalised over cups) exceeds ``th_target`` is the
declared target. For th_target in {0.6, 0.8} and every k:
precision = correct declarations / declarations, recall = correct declarations / trials,
f = 2PR / (P + R) (0 when nothing is correct).

``--checkpoint`` takes model folders (config.json + model.safetensors), training output
folders (the best / latest checkpoint inside is used), or a folder of case folders such
as ``checkpoints/``. Two reference lines come with every case: chance (a guesser that
always names a uniformly random cup: P = R = mean 1/n_cups) and a scene-only baseline
(a conditional-logit model over per-cup scene features fitted on the training trials by
``intent.train`` and stored beside the weights): if the scene-only line is far above
chance, the data leaks the target.

``--adapt-first K``: the data folder is one operator's session (``intent.evaluate_adapt``): the
first K trials are evaluated one by one and learnt from (``intent.adapt``), the rest are the
test; the JSON adds ``adaptation`` (learning curve, update times, the online scores).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from intent.data import Trial, dataset_info, load_trials, trial_hand_inputs
from intent.ien import IEN, CheckpointError, cup_probabilities, scene_inputs
from sim.cli import non_negative_int

TH_TARGETS = (0.6, 0.8)
N_EVAL_FRAMES = 15
TABLE_FRAMES = (2, 4, 6, 8, 10, 12)
SCENE_BASELINE_NAME = "scene_baseline.json"
TRAINING_NAME = "training.json"  # intent.train's record of the run (config, data, step)
DEFAULT_AFFORDANCE_CHECKPOINT = "checkpoints/affordance"

# Kojima & Miura, Table 1 (f-values at frames 2, 4, 6, 8, 10, 12). The paper's RGB rows use
# hand extraction ("we include hand extraction for RGB images in the subsequent
# quantitative comparison"), so they sit beside our rgb-hand cases.
PAPER_TABLE1 = {
    "0.6": {"depth-ao": [.405, .487, .695, .745, .761, .725],
            "depth-o": [.038, .466, .600, .610, .625, .658],
            "rgb-hand-ao": [.242, .286, .350, .432, .568, .667],
            "rgb-hand-o": [.039, .145, .317, .286, .556, .691]},
    "0.8": {"depth-ao": [.175, .323, .507, .615, .675, .707],
            "depth-o": [.039, .113, .323, .355, .500, .556],
            "rgb-hand-ao": [.038, .172, .197, .338, .493, .640],
            "rgb-hand-o": [.000, .039, .113, .182, .276, .381]},
}
PAPER_NAMES = {"depth-ao": "Depth-AO", "depth-o": "Depth-O", "rgb-hand-ao": "RGB-AO",
               "rgb-hand-o": "RGB-O"}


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


# ----------------------------------------------------------------------------- scene-only

SCENE_FEATURES = ("cx", "cy", "w", "h", "contain", "wrap", "handle", "x_rank", "three_cups")


def scene_features(affordance: np.ndarray, cup_bboxes_px: np.ndarray, image_w: int,
                   image_h: int) -> np.ndarray:
    """Per-cup features (N, F) computed from the IEN's own scene input."""
    boxes = np.asarray(cup_bboxes_px)
    valid = boxes[:, 0] >= 0
    n = int(valid.sum())
    feats = np.zeros((len(boxes), len(SCENE_FEATURES)))
    cxs = [(b[0] + b[2]) / 2 for b in boxes]
    order = np.argsort([c if v else np.inf for c, v in zip(cxs, valid)])
    rank = np.empty(len(boxes))
    rank[order] = np.arange(len(boxes))
    for i, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
        if x0 < 0:
            continue
        patch = np.asarray(affordance)[y0:y1 + 1, x0:x1 + 1] if affordance is not None else None
        area = max(patch.size, 1) if patch is not None else 1
        frac = ([(patch == c).sum() / area for c in (1, 2, 3)] if patch is not None
                else [0.0, 0.0, 0.0])
        feats[i] = [(x0 + x1) / 2 / image_w, (y0 + y1) / 2 / image_h, (x1 - x0 + 1) / image_w,
                    (y1 - y0 + 1) / image_h, *frac, rank[i] / max(n - 1, 1), float(n == 3)]
    return feats


@dataclass
class SceneOnlyBaseline:
    """Conditional logit: score_i = w . features_i (+ pairwise-free), softmax over cups."""

    weights: list = field(default_factory=lambda: [0.0] * len(SCENE_FEATURES))
    scene: str = "ao"

    def probabilities(self, affordance, cup_bboxes_px, image_w, image_h) -> np.ndarray:
        x = scene_features(affordance if self.scene == "ao" else None, cup_bboxes_px,
                           image_w, image_h)
        s = x @ np.asarray(self.weights)
        s = np.where(np.asarray(cup_bboxes_px)[:, 0] >= 0, s, -np.inf)
        e = np.exp(s - s.max())
        return e / e.sum()

    @classmethod
    def fit(cls, trials: list[Trial], scene: str, image_w: int, image_h: int,
            l2: float = 1e-2) -> SceneOnlyBaseline:
        feats = [torch.tensor(scene_features(t.affordance if scene == "ao" else None,
                                             t.cup_bboxes_px, image_w, image_h))
                 for t in trials]
        masks = [torch.tensor(t.cup_bboxes_px[:, 0] >= 0) for t in trials]
        targets = [t.target_index for t in trials]
        w = torch.zeros(len(SCENE_FEATURES), dtype=torch.float64, requires_grad=True)
        opt = torch.optim.LBFGS([w], max_iter=200, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = l2 * (w ** 2).sum()
            for x, m, t in zip(feats, masks, targets):
                s = torch.where(m, x @ w, torch.tensor(-torch.inf, dtype=torch.float64))
                loss = loss - torch.log_softmax(s, 0)[t] / len(feats)
            loss.backward()
            return loss

        opt.step(closure)
        return cls(weights=[float(v) for v in w.detach()], scene=scene)

    def save(self, directory: Path) -> None:
        (Path(directory) / SCENE_BASELINE_NAME).write_text(json.dumps(
            {"kind": "scene-only conditional logit", "features": list(SCENE_FEATURES),
             "weights": self.weights, "scene": self.scene}, indent=2) + "\n")

    @classmethod
    def load(cls, directory: Path) -> SceneOnlyBaseline | None:
        p = Path(directory) / SCENE_BASELINE_NAME
        if not p.is_file():
            return None
        try:
            raw = json.loads(p.read_text())
            if raw["features"] != list(SCENE_FEATURES) or len(raw["weights"]) != len(SCENE_FEATURES):
                raise ValueError("feature list does not match this version")
            return cls(weights=[float(v) for v in raw["weights"]], scene=str(raw["scene"]))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{p} is not a valid scene-only baseline: {e}") from e


# ----------------------------------------------------------------------------- evaluation

def resolve_checkpoints(paths: list[str]) -> list[Path]:
    """Model folders from the --checkpoint arguments (see the module docstring)."""
    out = []
    for p in map(Path, paths):
        if (p / "config.json").is_file():
            out.append(p)
        elif (p / "best" / "config.json").is_file():
            out.append(p / "best")
        elif (p / "checkpoints").is_dir():
            steps = sorted((d for d in (p / "checkpoints").iterdir() if d.name.isdigit()),
                           key=lambda d: int(d.name))
            if not steps:
                raise CheckpointError(f"{p}/checkpoints holds no step folders")
            out.append(steps[-1] / "model")
        elif p.is_dir() and any((d / "config.json").is_file() for d in p.iterdir() if d.is_dir()):
            out += sorted(d for d in p.iterdir() if (d / "config.json").is_file()
                          and json.loads((d / "config.json").read_text()).get("model_type")
                          == "teleop-intent/ien")
        else:
            raise CheckpointError(f"{p} is not an IEN checkpoint (no config.json) "
                                  "nor a folder of them")
    return out


def affordance_scene(trial: Trial, affordance: str, aff_net) -> tuple[np.ndarray, np.ndarray]:
    """(affordance labels, cup boxes) the IEN sees: ground truth, or AffordanceNet's."""
    if affordance == "oracle":
        return trial.affordance, trial.cup_bboxes_px
    if trial.robot_rgb is None:
        raise ValueError(f"trial {trial.name} has no robot_rgb for the learned affordances")
    uses_depth = bool(getattr(getattr(aff_net, "config", None), "use_depth", False))
    depth_m = None
    if uses_depth:
        if trial.robot_depth_mm is None:
            raise ValueError(f"trial {trial.name} has no robot_depth_mm for the affordance net")
        depth_m = trial.robot_depth_mm.astype(np.float32) / 1000.0
    pred = aff_net.predict(trial.robot_rgb, depth_m)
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
                   baseline: SceneOnlyBaseline | None = None,
                   n_frames: int = N_EVAL_FRAMES) -> dict:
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
            bp = baseline.probabilities(labels, boxes, cfg.robot_width, cfg.robot_height)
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


# ----------------------------------------------------------------------------- output

def format_table(results: list[dict]) -> str:
    """Our cases beside the paper's Table 1 (f-values), plus chance and scene-only."""
    w = 28
    lines = []
    for th in (f"{t}" for t in TH_TARGETS):
        lines.append(f"{'th_target = ' + th + '  (f-value)':<{w}s}"
                     + "".join(f"{'frame ' + str(k):>10s}" for k in TABLE_FRAMES))

        def row(name, values):
            lines.append(f"{name:<{w}s}" + "".join(f"{v:10.3f}" for v in values))

        for r in results:
            f = r["th_target"][th]["f"]
            row(f"  ours  {r['case']}", [f[k - 1] for k in TABLE_FRAMES])
            if r["case"] in PAPER_TABLE1[th]:
                row(f"  paper {PAPER_NAMES[r['case']]}", PAPER_TABLE1[th][r["case"]])
        for r in results:
            row(f"  ours  {r['case']} top-1 acc", [r["top1"][k - 1] for k in TABLE_FRAMES])
        if results:
            row("  chance (random cup)", [results[0]["baselines"]["chance"]["f"]] * len(TABLE_FRAMES))
            for r in results:
                so = r["baselines"].get("scene_only")
                if so:
                    row(f"  scene-only ({r['case']})",
                        [so[th]["f"]] * len(TABLE_FRAMES))
                    row(f"  scene-only ({r['case']}) top-1",
                        [r["baselines"]["scene_only_top1"]] * len(TABLE_FRAMES))
        lines.append("")
    return "\n".join(lines)


def plot(results: list[dict], out: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    adaptive = [r for r in results if "adaptation" in r]
    n = len(TH_TARGETS) + bool(adaptive)
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4), sharey=True)
    if adaptive:
        _plot_learning_curves(axes[-1], adaptive)
        axes = axes[:-1]
    for ax, th in zip(axes, (f"{t}" for t in TH_TARGETS)):
        for r in results:
            ax.plot(r["frames"], r["th_target"][th]["f"], marker="o", ms=3, label=r["case"])
            if r["case"] in PAPER_TABLE1[th]:
                ax.plot(TABLE_FRAMES, PAPER_TABLE1[th][r["case"]], ls=":", marker="x",
                        color=ax.lines[-1].get_color(), label=f"paper {PAPER_NAMES[r['case']]}")
        if results:
            ax.axhline(results[0]["baselines"]["chance"]["f"], color="k", ls="--", lw=1,
                       label="chance")
            so = results[0]["baselines"].get("scene_only")
            if so:
                ax.axhline(so[th]["f"], color="gray", ls="-.", lw=1, label="scene-only")
        ax.set_title(f"th_target = {th}")
        ax.set_xlabel("frame")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("f-value")
    axes[-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _plot_learning_curves(ax, results: list[dict]) -> None:
    """--adapt-first: f (th 0.6) at frame 8 on the test trials against the reaches learnt."""
    for r in results:
        curve = r["adaptation"]["learning_curve"]
        n = [p["adaptation_reaches"] for p in curve]
        ax.plot(n, [p["f_frame8"] for p in curve], marker="o", ms=3, label=f"{r['case']}, acted on")
        ax.plot(n, [p["f_frame8_adapted"] for p in curve], marker="s", ms=3, ls="--",
                color=ax.lines[-1].get_color(), label=f"{r['case']}, adapted IEN")
    ax.set_title("learning curve: f (th 0.6) at frame 8, test trials")
    ax.set_xlabel("adaptation reaches")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")


@dataclass
class EvaluateConfig:
    checkpoint: list = field(default_factory=list, metadata={
        "help": "IEN model folder(s), training output folder(s), or a folder of case folders"})
    data: str = field(default="", metadata={"help": "folder of trial files (index.json optional)"})
    json: str = field(default="", metadata={"help": "write the metrics JSON here"})
    table: bool = field(default=False, metadata={"help": "print our cases beside Table 1"})
    plot: str = field(default="", metadata={"help": "draw f-value vs frame to this PNG"})
    affordance: str = field(default="oracle", metadata={
        "help": "scene input: oracle (ground-truth labels/boxes) or learned (AffordanceNet)"})
    affordance_checkpoint: str = field(default=DEFAULT_AFFORDANCE_CHECKPOINT, metadata={
        "help": "AffordanceNet folder for --affordance learned"})
    threads: int = field(default=1, metadata={"help": "torch threads (cores are shared)"})
    adapt_first: int | None = field(default=None, metadata={
        "help": "one operator's trials: learn from the first K (each evaluated first), test on the rest"})
    adapt_state: str = field(default="", metadata={
        "help": "--adapt-first: start from this saved operator state (made for the same checkpoint)"})
    save_adapt_state: str = field(default="", metadata={
        "help": "--adapt-first: write the operator state after the K reaches here (one checkpoint)"})


def parse_args(argv=None) -> EvaluateConfig:
    p = argparse.ArgumentParser(prog="python -m intent.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", nargs="+", required=True,
                   help=EvaluateConfig.__dataclass_fields__["checkpoint"].metadata["help"])
    p.add_argument("--data", required=True, help="folder of trial files (index.json optional)")
    p.add_argument("--json", default="", help="write the metrics JSON here")
    p.add_argument("--table", action="store_true", help="print our cases beside Table 1")
    p.add_argument("--plot", default="", help="draw f-value vs frame to this PNG")
    p.add_argument("--affordance", choices=("learned", "oracle"), default="oracle",
                   help=EvaluateConfig.__dataclass_fields__["affordance"].metadata["help"])
    p.add_argument("--affordance-checkpoint", dest="affordance_checkpoint",
                   default=DEFAULT_AFFORDANCE_CHECKPOINT,
                   help="AffordanceNet folder for --affordance learned")
    p.add_argument("--threads", type=int, default=1, help="torch threads (cores are shared)")
    for flag in ("adapt_first", "adapt_state", "save_adapt_state"):
        meta = EvaluateConfig.__dataclass_fields__[flag].metadata
        p.add_argument("--" + flag.replace("_", "-"), dest=flag, help=meta["help"],
                       **({"type": non_negative_int, "default": None, "metavar": "K"}
                          if flag == "adapt_first" else {"default": "", "metavar": "DIR"}))
    cfg = EvaluateConfig(**vars(p.parse_args(argv)))
    if cfg.adapt_first is None and (cfg.adapt_state or cfg.save_adapt_state):
        p.error("--adapt-state and --save-adapt-state go with --adapt-first K")
    return cfg



def _evaluate_adaptive(cfg: EvaluateConfig, d: Path, trials: list[Trial], aff_net, baseline,
                       n_checkpoints: int) -> dict:
    from intent.adapt import AdaptationError
    from intent.evaluate_adapt import evaluate_adaptive

    if cfg.save_adapt_state and n_checkpoints > 1:
        raise SystemExit("error: --save-adapt-state takes one --checkpoint (a state belongs to one model)")
    try:
        r, adapter = evaluate_adaptive(d, trials, cfg.adapt_first, affordance=cfg.affordance, aff_net=aff_net,
                                       baseline=baseline, state=Path(cfg.adapt_state) if cfg.adapt_state else None)
        if cfg.save_adapt_state:
            adapter.save_state(cfg.save_adapt_state)
    except AdaptationError as e:
        raise SystemExit(f"error: {e}") from None
    a = r["adaptation"]
    print(f"{r['case']:<12s} operator {a['operator']}: f(th 0.6) at frame {8} on {a['n_test']} test trials after "
          + ", ".join(f"{p['adaptation_reaches']}: {p['f_frame8']:.3f}" for p in a["learning_curve"])
          + f" adaptation reaches; update {a['update_s']['median']:.2f} s (max {a['update_s']['max']:.2f})",
          file=sys.stderr)
    return r


def main(argv=None) -> list[dict]:
    cfg = parse_args(argv)
    torch.set_num_threads(cfg.threads)
    aff_net = None
    if cfg.affordance == "learned":
        try:
            from intent.affordance_net import AffordanceNet
        except ImportError as e:
            raise SystemExit(f"--affordance learned needs intent.affordance_net: {e}") from e
        aff_net = AffordanceNet.from_pretrained(cfg.affordance_checkpoint)
    try:
        model_dirs = resolve_checkpoints(cfg.checkpoint)
    except CheckpointError as e:
        raise SystemExit(f"error: {e}") from e
    results = []
    trials_cache: dict[tuple, list[Trial]] = {}
    for d in model_dirs:
        try:
            model = IEN.from_pretrained(d)
            baseline = SceneOnlyBaseline.load(d)
        except CheckpointError as e:
            raise SystemExit(f"error: {e}") from e
        key = (model.config.modality, model.config.hand_height, model.config.hand_width)
        if key not in trials_cache:
            try:
                trials_cache[key] = load_trials(cfg.data, model.config,
                                                keep_robot_images=cfg.affordance == "learned")
            except ValueError as e:
                raise SystemExit(f"error: {e}") from e
        if cfg.adapt_first is None:
            r = evaluate_model(model, trials_cache[key], cfg.affordance, aff_net, baseline)
        else:
            r = _evaluate_adaptive(cfg, d, trials_cache[key], aff_net, baseline, len(model_dirs))
        r["checkpoint"] = str(d)
        r["model_config"] = model.config.to_dict()
        r["data"] = dataset_info(cfg.data)
        training = d / TRAINING_NAME  # written by intent.train beside the best model
        if training.is_file():
            try:
                r["training"] = json.loads(training.read_text())
            except json.JSONDecodeError as e:
                raise SystemExit(f"error: {training} is not valid JSON: {e}") from e
        results.append(r)
        f6 = r["th_target"]["0.6"]["f"]
        print(f"{r['case']:<12s} {d}: f(th 0.6) at frames 2..12: "
              + " ".join(f"{f6[k - 1]:.3f}" for k in TABLE_FRAMES), file=sys.stderr)
    if cfg.json:
        payload = results[0] if len(results) == 1 else {"cases": {r["case"]: r for r in results}}
        Path(cfg.json).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.json).write_text(json.dumps(payload, indent=1) + "\n")
    if cfg.table:
        print(format_table(results))
    if cfg.plot:
        plot(results, cfg.plot)
    return results


if __name__ == "__main__":
    main()
