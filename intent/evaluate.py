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
import dataclasses
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from intent.data import Trial, dataset_info, load_trials
from intent.ien import IEN, CheckpointError
from intent.scoring import (  # noqa: F401  (the metrics' names, as importable from here as before)
    N_EVAL_FRAMES,
    TABLE_FRAMES,
    TH_TARGETS,
    affordance_scene,
    box_iou,
    curves,
    declare,
    evaluate_model,
    match_boxes,
    prf,
    trial_probabilities,
)
from sim.cli import OneLineArgumentParser, check_output_dir, check_output_file, fail, int_in, non_negative_int

SCENE_BASELINE_NAME = "scene_baseline.json"
TRAINING_NAME = "training.json"  # intent.train's record of the run (config, data, step)
DEFAULT_AFFORDANCE_CHECKPOINT = "checkpoints/affordance"
PROG = "python -m intent.evaluate"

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
        if all("f_frame8_adapted" in p for p in curve):  # the IEN's: the adapted one beside the one acted on
            ax.plot(n, [p["f_frame8_adapted"] for p in curve], marker="s", ms=3, ls="--",
                    color=ax.lines[-1].get_color(), label=f"{r['case']}, adapted IEN")
    ax.set_title("learning curve: f (th 0.6) at frame 8, test trials")
    ax.set_xlabel("adaptation reaches")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")


def _flag(help: str, default=None, **argparse_kw):
    """A config field that is also a flag: its help and argparse settings in one place."""
    kw = {"default": default} if not callable(default) else {"default_factory": default}
    return field(**kw, metadata={"help": help, "argparse": argparse_kw})


@dataclass
class EvaluateConfig:
    data: str = _flag("folder of trial files (index.json optional)", "", required=True)
    estimator: str = _flag("the estimator scored: ien (the --checkpoint IENs, the paper's Table 1), motion, fusion, "
                           "another built-in of intent.estimators or module:Class", "ien")
    checkpoint: list = _flag("IEN model folder(s), training output folder(s), or a folder of case folders "
                             "(--estimator ien; fusion: its IEN, default the fusion folder's)", list, nargs="+")
    motion_checkpoint: str = _flag("--estimator motion / fusion / gaze-fusion: their folder (default: the shipped "
                                   "checkpoints/motion / checkpoints/fusion / checkpoints/gaze-fusion)", "",
                                   metavar="DIR")
    json: str = _flag("write the metrics JSON here", "")
    table: bool = _flag("print our cases beside Table 1", False, action="store_true")
    plot: str = _flag("draw f-value vs frame to this PNG", "")
    affordance: str = _flag("scene input: oracle (ground-truth labels/boxes) or learned (AffordanceNet)",
                            "oracle", choices=("learned", "oracle"))
    affordance_checkpoint: str = _flag("AffordanceNet folder for --affordance learned", DEFAULT_AFFORDANCE_CHECKPOINT)
    threads: int = _flag("torch threads (cores are shared)", 1,
                         type=int_in(1, 1024))  # (torch refuses 0 and overflows at 2**31; the same range on any machine)
    adapt_first: int | None = _flag("one operator's trials: learn from the first K (each evaluated first), test on "
                                    "the rest (the IEN: intent.adapt; motion, fusion: intent.motion_adapt)", None,
                                    type=non_negative_int, metavar="K")
    adapt_state: str = _flag("--adapt-first: start from this saved operator state (made for the same model)", "",
                             metavar="DIR")
    save_adapt_state: str = _flag("--adapt-first: write the operator state after the K reaches here (one model)", "",
                                  metavar="DIR")


def parse_args(argv=None) -> EvaluateConfig:
    p = OneLineArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(EvaluateConfig):
        p.add_argument("--" + f.name.replace("_", "-"), dest=f.name, help=f.metadata["help"],
                       default=f.default_factory() if callable(f.default_factory) else f.default,
                       **f.metadata["argparse"])
    cfg = EvaluateConfig(**vars(p.parse_args(argv)))
    if cfg.adapt_first is None and (cfg.adapt_state or cfg.save_adapt_state):
        p.error("--adapt-state and --save-adapt-state go with --adapt-first K")
    if cfg.estimator == "ien" and not cfg.checkpoint:
        p.error("--estimator ien needs --checkpoint DIR [DIR ...]")
    if cfg.estimator not in ("ien", "fusion", "gaze-fusion") and cfg.checkpoint:
        p.error(f"--checkpoint: the IEN's; --estimator {cfg.estimator} reads none (--motion-checkpoint for motion)")
    return cfg


class EvaluateError(Exception):
    """A problem with the inputs: one line on stderr, exit 2."""


def _evaluate_adaptive(cfg: EvaluateConfig, d: Path, trials: list[Trial], aff_net, baseline,
                       n_checkpoints: int) -> dict:
    from intent.adapt import AdaptationError
    from intent.evaluate_adapt import evaluate_adaptive

    if cfg.save_adapt_state and n_checkpoints > 1:
        raise EvaluateError("--save-adapt-state takes one --checkpoint (a state belongs to one model)")
    try:
        r, adapter = evaluate_adaptive(d, trials, cfg.adapt_first, affordance=cfg.affordance, aff_net=aff_net,
                                       baseline=baseline, state=Path(cfg.adapt_state) if cfg.adapt_state else None)
        if cfg.save_adapt_state:
            adapter.save_state(cfg.save_adapt_state)
    except AdaptationError as e:
        raise EvaluateError(e) from None
    a = r["adaptation"]
    print(f"{r['case']:<12s} operator {a['operator']}: f(th 0.6) at frame {8} on {a['n_test']} test trials after "
          + ", ".join(f"{p['adaptation_reaches']}: {p['f_frame8']:.3f}" for p in a["learning_curve"])
          + f" adaptation reaches; update {a['update_s']['median']:.2f} s (max {a['update_s']['max']:.2f})",
          file=sys.stderr)
    return r


def load_affordance_net(cfg: EvaluateConfig):
    if cfg.affordance != "learned":
        return None
    from intent.affordance_net import AffordanceNet

    try:
        return AffordanceNet.from_pretrained(cfg.affordance_checkpoint)
    except (OSError, ValueError) as e:
        raise EvaluateError(f"--affordance-checkpoint {cfg.affordance_checkpoint}: {e}") from None


def evaluate_ien_checkpoints(cfg: EvaluateConfig, aff_net) -> list[dict]:
    """--estimator ien: each checkpoint on the folder's trials (the paper's Table 1)."""
    try:
        model_dirs = resolve_checkpoints(cfg.checkpoint)
    except CheckpointError as e:
        raise EvaluateError(e) from None
    results, trials_cache = [], {}
    for d in model_dirs:
        try:
            model = IEN.from_pretrained(d)
            baseline = SceneOnlyBaseline.load(d)
        except CheckpointError as e:
            raise EvaluateError(e) from None
        key = (model.config.input.modality, model.config.input.hand_height, model.config.input.hand_width)
        if key not in trials_cache:
            try:
                trials_cache[key] = load_trials(cfg.data, model.config, keep_robot_images=cfg.affordance == "learned")
            except ValueError as e:
                raise EvaluateError(e) from None
        if cfg.adapt_first is None:
            r = evaluate_model(model, trials_cache[key], cfg.affordance, aff_net, baseline)
        else:
            r = _evaluate_adaptive(cfg, d, trials_cache[key], aff_net, baseline, len(model_dirs))
        r["checkpoint"] = str(d)
        r["model_config"] = model.config.to_dict()
        training = d / TRAINING_NAME  # written by intent.train beside the best model
        if training.is_file():
            try:
                r["training"] = json.loads(training.read_text())
            except json.JSONDecodeError as e:
                raise EvaluateError(f"{training} is not valid JSON: {e}") from None
        results.append(r)
    return results


def evaluate_named_estimator(cfg: EvaluateConfig, aff_net) -> dict:
    """Any other estimator by name (``intent.evaluate_estimator``); motion and fusion adapt with --adapt-first."""
    from intent.estimators import EstimatorError, make_estimator
    from intent.evaluate_estimator import evaluate_adaptive_estimator, evaluate_estimator, load_recordings
    from intent.motion_adapt import MotionAdaptationError
    from sim.recording import RecordingError

    adapts = cfg.adapt_first is not None and cfg.estimator in ("motion", "fusion")
    try:
        estimator = make_estimator(cfg.estimator, checkpoint=cfg.checkpoint[0] if cfg.checkpoint else None,
                                   motion_checkpoint=cfg.motion_checkpoint or None, adapt=adapts,
                                   adapt_state=cfg.adapt_state or None)
        trials = load_recordings(cfg.data)
        if getattr(estimator, "modality", "depth") == "depth" and cfg.estimator in ("motion", "fusion"):
            missing = [t["name"] for t in trials if not np.any(t["hand_depth_mm"])]
            if missing:
                raise EvaluateError(f"--estimator {cfg.estimator} reads hand depth: {missing[0]} has none "
                                    f"(all zeros){f' (and {len(missing) - 1} more)' if len(missing) > 1 else ''}")
        if cfg.adapt_first is None:
            return evaluate_estimator(estimator, trials, cfg.estimator, cfg.affordance, aff_net)
        r = evaluate_adaptive_estimator(estimator, trials, cfg.estimator, cfg.adapt_first, cfg.affordance, aff_net)
        if cfg.save_adapt_state:
            getattr(estimator, "motion", estimator).operator.save_state(cfg.save_adapt_state)
        return r
    except (EstimatorError, MotionAdaptationError, RecordingError, OSError, ValueError) as e:
        raise EvaluateError(f"--estimator {cfg.estimator}: {e}") from None


def check_outputs(cfg: EvaluateConfig) -> None:
    """Refuse unwritable outputs before any work (nothing half-written)."""
    try:
        for flag, path, suffixes in (("--json", cfg.json, (".json",)), ("--plot", cfg.plot, (".png",))):
            if path:
                check_output_file(path, flag, suffixes)
        if cfg.save_adapt_state:
            check_output_dir(cfg.save_adapt_state, "--save-adapt-state")
    except ValueError as e:
        raise EvaluateError(e) from None


def run(cfg: EvaluateConfig) -> list[dict]:
    torch.set_num_threads(cfg.threads)
    check_outputs(cfg)
    aff_net = load_affordance_net(cfg)
    results = (evaluate_ien_checkpoints(cfg, aff_net) if cfg.estimator == "ien"
               else [evaluate_named_estimator(cfg, aff_net)])
    for r in results:
        r["data"] = dataset_info(cfg.data)
        f6 = r["th_target"]["0.6"]["f"]
        print(f"{r['case']:<12s} {r.get('checkpoint', cfg.motion_checkpoint or cfg.estimator)}: f(th 0.6) at frames "
              "2..12: " + " ".join(f"{f6[k - 1]:.3f}" for k in TABLE_FRAMES), file=sys.stderr)
    if cfg.json:
        payload = results[0] if len(results) == 1 else {"cases": {r["case"]: r for r in results}}
        Path(cfg.json).parent.mkdir(parents=True, exist_ok=True)
        Path(cfg.json).write_text(json.dumps(payload, indent=1) + "\n")
    if cfg.table:
        print(format_table(results))
    if cfg.plot:
        plot(results, cfg.plot)
    return results


def main(argv=None) -> list[dict]:
    cfg = parse_args(argv)
    try:
        return run(cfg)
    except EvaluateError as e:
        raise SystemExit(fail(PROG, e)) from None


if __name__ == "__main__":
    main()
