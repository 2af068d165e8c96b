"""What an episode looks like: the probability plot and the video."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenarios.config import PickupError


@dataclass
class EpisodeLog:
    t_s: list[float] = field(default_factory=list)
    probs: list[list[float]] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    phases: list[tuple[float, str]] = field(default_factory=list)


def plot_episode(log: EpisodeLog, ep: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    if log.probs:
        probs = np.array(log.probs)
        for i in range(probs.shape[1]):
            ax.plot(log.t_s, probs[:, i], marker="o", ms=3, label=f"cup {i}" + (" (target)" if i == ep.get("target_perceived") else ""))
    ax.axhline(ep.get("th_target", 0.6), color="grey", ls=":", label="th_target")
    if ep.get("commit_s") is not None:
        ax.axvline(ep["commit_s"], color="k", ls="--", label=f"commit (frame {ep['commit_frame']})")
    if ep.get("confirmation_arrived_s") is not None:
        ax.axvline(ep["confirmation_arrived_s"], color="r", ls="--", label="confirmation arrives")
    if ep.get("completion_s") is not None:
        ax.axvline(ep["completion_s"], color="g", ls="-", label="cup lifted 5 cm")
    phases = log.phases + [(ep.get("completion_s") or (log.phases[-1][0] if log.phases else 0.0), "end")]
    colors = {"idle": "#eeeeee", "hedge": "#ffe9b0", "reach": "#cfe3ff", "wait": "#e0d0ff", "approach": "#b0f0d0",
              "close": "#ffc0c0", "lift": "#c0ffc0", "hold": "#c0ffc0"}
    for (t0, name), (t1, _) in zip(phases[:-1], phases[1:]):
        ax.axvspan(t0, t1, ymin=0, ymax=0.06, color=colors.get(name, "#dddddd"))
        if t1 - t0 > 0.3:
            ax.text((t0 + t1) / 2, 0.02, name, ha="center", va="bottom", fontsize=7)
    ax.set_xlabel("time since the reach started (s)")
    ax.set_ylabel("cup probability")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{ep['mode']} episode, trial {ep['trial']}: completion {ep.get('completion_s') or float('nan'):.2f} s")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class VideoWriter:
    """Three panels: the robot view the IEN reads (at reset) with its current heatmap
    overlaid, the robot's live head camera, and the user's hand (depth) view."""

    def __init__(self, path: Path, trial: dict, every_ticks: int = 8):
        import cv2

        self.cv2, self.trial, self.every = cv2, trial, every_ticks
        self.writer = None
        self.path = path
        self.n = 0
        self.reference_rgb: np.ndarray | None = None

    def __call__(self, scene, session, heat: np.ndarray | None) -> None:
        cv2 = self.cv2
        if self.reference_rgb is None:
            self.reference_rgb = scene.observe()["rgb"]
        self.n += 1
        if self.n % self.every:
            return
        view = self.reference_rgb.astype(np.float32)
        if heat is not None:
            hm = cv2.resize(heat / max(float(heat.max()), 1e-9), (view.shape[1], view.shape[0]))
            view = 0.6 * view + 0.4 * cv2.applyColorMap((hm * 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
        size = (320, 240)
        view = cv2.resize(view.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        live = cv2.resize(scene.observe()["rgb"], size, interpolation=cv2.INTER_NEAREST)
        t = scene.t_s
        k = min(int(t * float(self.trial["fps"])), len(self.trial["t_s"]) - 1)
        d = np.clip(self.trial["hand_depth_mm"][k].astype(np.float32) / 1500.0 * 255, 0, 255).astype(np.uint8)
        hand = cv2.resize(cv2.applyColorMap(d, cv2.COLORMAP_BONE), size, interpolation=cv2.INTER_NEAREST)
        frame = np.concatenate([view[..., ::-1], live[..., ::-1], hand], axis=1).copy()
        cv2.putText(frame, f"t {t:5.2f} s  robot: {session.phase}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1)
        cv2.putText(frame, f"hand frame {k + 1}", (646, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        if self.writer is None:
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (frame.shape[1], 240))
            if not self.writer.isOpened():
                raise PickupError(f"--video {self.path}: cannot open a video writer there")
        self.writer.write(frame)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
