"""How much do the first k frames of a reach say about its target, given the exact grip path?

    python scripts/reach_probe.py --train DIR --test DIR [DIR ...] [--frames 8 10]
                                  [--people recorded|population|NAME] [--resample N] [--json OUT]

A reference for the IEN's early frames (docs/results.md, "How early the target can be known"): a
small MLP scores every cup from the ground-truth grip-centre displacement of frames 1..k-1
(relative to frame 0, room frame; no images, no sensor noise) and the cup's position in the
robot camera, softmax over the cups, fitted on the training scenes; reported is its top-1
accuracy on each test folder's recorded reaches. It reads only the grip path, not the wrist
angles: the generator turns the wrist without noise, so exact angles would reveal the target
from the first frames (an artefact no camera resolves and no person shows).

Training reaches (``--people``, ``--resample``): ``recorded`` with ``--resample 0`` takes the
recorded paths as they are; otherwise every training scene gets ``--resample`` fresh generator
reaches to its recorded target, by the trial's own person (``recorded``), by a new person from
the population prior each (``population``; never a named user) or by one named user (e.g.
``gus``: the probe then knows the test user). An f-value of 0.9 needs a top-1 accuracy of at
least 0.82 (f = 2c / (d + n) <= 2c / (c + n) with c correct declarations out of d in n trials).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.recording import load_trial  # noqa: E402
from sim.trial_maker import population_user  # noqa: E402
from sim.user import ReachGoal, UserStyle, generate_reach, grasp_point_world, perceived_target_m, user_style  # noqa: E402

CUP_LIFT_M = 0.05  # the cup point whose ray the probe is given (about mid-height)


@dataclass
class ProbeConfig:
    train: Path
    test: list[Path]
    frames: list[int] = field(default_factory=lambda: [8])  # k: frames 0..k-1 are seen
    people: str = "recorded"  # recorded | population | a named user
    resample: int = 0  # fresh generator reaches per training scene (0: the recorded paths)
    steps: int = 4000  # Adam steps, batches of 512
    seed: int = 0
    json: Path | None = None


def read_trials(folder: Path) -> list[dict]:
    files = sorted(Path(folder).glob("trial_*.npz"))
    if not files:
        raise SystemExit(f"reach_probe: no trial_*.npz in {folder}")
    out = []
    for f in files:
        tr = load_trial(f)
        target = tr["scene_json"]["cups"][int(tr["target_index"])]
        cup = SimpleNamespace(position_m=np.asarray(target["position_m"], float), radius_m=target["radius_m"],
                              height_m=target["height_m"], handle_center_m=lambda c=target: np.asarray(c["handle_center_m"]))
        out.append({"grip_m": tr["grip_center_m"], "cups_m": tr["cup_positions_m"], "world_T_camera": tr["robot_world_T_camera"],
                    "target": int(tr["target_index"]), "grasp": tr["grasp_type"], "style": UserStyle.from_json(tr["user_style"]),
                    "goal_world_m": grasp_point_world(cup, tr["grasp_type"], tr["robot_world_T_camera"])})
    return out


def cup_features(trial: dict) -> np.ndarray:
    """Per cup: its ray in the robot camera (x/z, y/z) and its depth, what the HMD shows."""
    T = np.linalg.inv(trial["world_T_camera"])
    pc = (T[:3, :3] @ (trial["cups_m"] + [0, 0, CUP_LIFT_M]).T).T + T[:3, 3]
    return np.concatenate([pc[:, :2] / pc[:, 2:3], pc[:, 2:3]], 1)


def reach_paths(trials: list[dict], cfg: ProbeConfig, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(grip displacement (15, 3), cup features, target) per reach."""
    out = []
    for i, tr in enumerate(trials):
        feats = cup_features(tr)
        if cfg.resample == 0:
            out.append((tr["grip_m"][:16] - tr["grip_m"][0], feats, tr["target"]))
            continue
        for r in range(cfg.resample):
            if cfg.people == "recorded":
                style = tr["style"]
            elif cfg.people == "population":
                style = population_user(cfg.seed + 7919 * (i + 1), r)
            else:
                style = user_style(cfg.people)
            goal = ReachGoal(perceived_target_m(tr["goal_world_m"], tr["world_T_camera"], style), tr["grasp"], 0.05)
            g = generate_reach(style, goal, rng, n_frames=16)["grip_center_m"]
            out.append((g - g[0], feats, tr["target"]))
    return out


def tensors(paths, k: int):
    hand = torch.tensor(np.stack([p[1:k].reshape(-1) for p, _, _ in paths]) * 10.0, dtype=torch.float32)  # decimetres
    n = max(len(c) for _, c, _ in paths)
    cups = torch.zeros(len(paths), n, 3)
    valid = torch.zeros(len(paths), n, dtype=torch.bool)
    for i, (_, c, _) in enumerate(paths):
        cups[i, :len(c)] = torch.tensor(c, dtype=torch.float32)
        valid[i, :len(c)] = True
    return hand, cups, valid, torch.tensor([t for _, _, t in paths])


class CupScorer(torch.nn.Module):
    def __init__(self, hand_dim: int):
        super().__init__()
        self.mlp = torch.nn.Sequential(torch.nn.Linear(hand_dim + 3, 128), torch.nn.ReLU(), torch.nn.Linear(128, 128),
                                       torch.nn.ReLU(), torch.nn.Linear(128, 1))

    def forward(self, hand, cups, valid):
        x = torch.cat([hand[:, None].expand(-1, cups.shape[1], -1), cups], -1)
        return self.mlp(x)[..., 0].masked_fill(~valid, -1e9)


def fit(paths, k: int, cfg: ProbeConfig) -> CupScorer:
    torch.manual_seed(cfg.seed)
    hand, cups, valid, y = tensors(paths, k)
    model = CupScorer(hand.shape[1])
    opt = torch.optim.Adam(model.parameters(), 3e-3, weight_decay=1e-4)
    for _ in range(cfg.steps):
        i = torch.randint(len(y), (512,))
        loss = torch.nn.functional.cross_entropy(model(hand[i], cups[i], valid[i]), y[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model


def top1(model: CupScorer, paths, k: int) -> float:
    hand, cups, valid, y = tensors(paths, k)
    with torch.no_grad():
        return float((model(hand, cups, valid).argmax(1) == y).float().mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", type=Path, required=True)
    ap.add_argument("--test", type=Path, nargs="+", required=True)
    ap.add_argument("--frames", type=int, nargs="+", default=[8])
    ap.add_argument("--people", default="recorded")
    ap.add_argument("--resample", type=int, default=0)
    ap.add_argument("--steps", type=int, default=ProbeConfig.steps)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    cfg = ProbeConfig(**vars(ap.parse_args(argv)))
    if cfg.people not in ("recorded", "population"):
        try:
            user_style(cfg.people)
        except ValueError as exc:
            ap.error(str(exc))
    if cfg.people != "recorded" and cfg.resample == 0:
        ap.error("--people other than 'recorded' needs --resample N (fresh reaches)")
    if any(not 2 <= k <= 16 for k in cfg.frames):
        ap.error("--frames must lie in 2..16")
    torch.set_num_threads(1)
    train = reach_paths(read_trials(cfg.train), cfg, np.random.default_rng(cfg.seed))
    tests = {str(d): reach_paths(read_trials(d), ProbeConfig(d, []), None) for d in cfg.test}  # recorded paths
    rows = []
    for k in cfg.frames:
        model = fit(train, k, cfg)
        row = {"frames": k, "train_top1": top1(model, train, k), **{d: top1(model, p, k) for d, p in tests.items()}}
        rows.append(row)
        print(f"k={k:2d}  train {row['train_top1']:.3f}  " + "  ".join(f"{d}: {row[d]:.3f}" for d in tests), flush=True)
    if cfg.json:
        cfg.json.write_text(json.dumps({"config": {**vars(cfg), "train": str(cfg.train), "test": [str(t) for t in cfg.test],
                                                   "json": str(cfg.json)}, "n_train_reaches": len(train), "rows": rows},
                                       indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
