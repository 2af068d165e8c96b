"""What an episode looks like: the probability plot and the video."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenarios.config import PickupError

# the session's phases (control.session.PickSession.phase), one colour each in the plot and the video
PHASE_COLORS = {"idle": "#eeeeee", "hedge": "#ffe9b0", "reach": "#cfe3ff", "wait": "#e0d0ff", "approach": "#b0f0d0",
                "close": "#ffc0c0", "regrasp": "#ffd8a0", "lift": "#c0ffc0", "held": "#c0ffc0", "failed": "#ff8080"}


@dataclass
class EpisodeLog:
    """What the episode appends as it runs (``scenarios.episode``): each estimate's arrival time,
    per-cup probabilities and hand frame (1-based), and each phase change (time, phase)."""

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
    for (t0, name), (t1, _) in zip(phases[:-1], phases[1:]):
        ax.axvspan(t0, t1, ymin=0, ymax=0.06, color=PHASE_COLORS.get(name, "#dddddd"))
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


# ----------------------------------------------------------------------------- video
THIRD_PERSON_SIZE = (640, 480)  # the robot at the table; the frame's height is at least this
SIDE_SIZE = (320, 240)  # the head view and the hand view, stacked beside it
STRIP_HEIGHT = 120  # the per-cup probabilities and the events, under both
# a fixed camera on the robot's right (-y), behind the table's edge and above: the base's drive
# toward the table (forward and sideways), the arm's reach, the grasp and the lift in one view
# (TinyRenderer at 640 x 480: ~0.1 s of wall a frame, ~3 s a simulated second at 30 fps; only the one
# episode --video shows pays it)
THIRD_PERSON_EYE_M = (0.5, -1.45, 1.6)
THIRD_PERSON_LOOK_M = (0.45, 0.0, 0.66)
THIRD_PERSON_FOV_V_DEG = 48.0
CUP_COLORS_BGR = ((0, 165, 255), (255, 200, 0), (220, 80, 255), (80, 220, 80))  # perceived cup 0, 1, 2, ...
EVENT_BANNER_S = 1.0  # an event is written across the robot view this long
TITLE_BAR_PX = 22
# the phases listed among the events (failed: with the session's message)
PHASE_EVENTS = {"hedge": "hedging toward the likely cups", "close": "hand closes", "regrasp": "hand re-opens to regrasp",
                "lift": "lift", "held": "lift done", "failed": None}
HAND_NEAR_MM, HAND_FAR_MM = 250.0, 900.0  # the hand view's colour ramp (near red, far blue)


def look_at(eye_m, target_m) -> np.ndarray:
    """world_T_camera (optical convention: x right, y down, z forward) of a camera at ``eye_m``
    looking at ``target_m``, its x axis level."""
    eye, target = np.asarray(eye_m, float), np.asarray(target_m, float)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    world_T_camera = np.eye(4)
    world_T_camera[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    world_T_camera[:3, 3] = eye
    return world_T_camera


def project_px(intrinsics: np.ndarray, world_T_camera: np.ndarray, point_m) -> tuple[int, int] | None:
    """The pixel (column, row) of a world point, None behind the camera."""
    p = world_T_camera[:3, :3].T @ (np.asarray(point_m, float) - world_T_camera[:3, 3])
    if p[2] <= 1e-6:
        return None
    u, v, w = intrinsics @ p
    return int(round(u / w)), int(round(v / w))


def _bgr(hex_color: str) -> tuple[int, int, int]:
    r, g, b = (int(hex_color[i:i + 2], 16) for i in (1, 3, 5))
    return b, g, r


def _text(cv2, img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.45,
          color: tuple[int, int, int] = (255, 255, 255), thick: int = 1, outline: bool = False) -> None:
    """Text; ``outline``: with a dark outline, readable on a rendered picture."""
    if outline:
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


# ----------------------------------------------------------------------------- the pictures' scene
# The third-person view, the video and the live page are rendered in a copy of the trial's table
# (LookScene: its own PyBullet client, the same config and seed, so the same cups) where TIAGo wears
# its URDF's visual meshes and colours ("full") and the table and floor are plain
# calm colours. The simulation's own client keeps its box visuals and textures: the head camera's
# images, which the estimators and the perception read, do not change.
LOOK_VISUALS = "full"
TABLE_RGB, TABLE_LEG_RGB, FLOOR_RGB = (0.62, 0.53, 0.42), (0.40, 0.35, 0.30), (0.42, 0.45, 0.48)
MARK_MARGIN_M = 0.012  # the outline of the predicted cup: this far outside the cup


def robot_state(scene, session=None, probs=None) -> dict:
    """What a LookScene needs to show the robot and the cups as they are now, and the marks drawn on
    the cups (the perceived cups' indices at the true cups, ``probs`` and the outlined cup)."""
    robot = scene.robot
    return {"base": tuple(float(v) for v in robot.base_xy_yaw),
            "joints": {n: float(q) for n, q in robot.joint_positions().items()},
            "cups": [(c["position_m"].tolist(), c["orientation_xyzw"].tolist()) for c in scene.cup_poses()],
            "marks": true_cup_marks(scene, session), "probs": None if probs is None else [float(v) for v in probs],
            "outlined": outlined_cup(session, probs)}


def outlined_cup(session, probs) -> int | None:
    """The cup outlined in the pictures: the robot's goal once it has one, else the estimator's most
    probable cup (None before either)."""
    goal = getattr(session, "goal", None)
    if goal is not None:
        return int(goal[0])
    return None if probs is None or not len(probs) else int(np.argmax(probs))


def estimate_marks(session) -> list[dict]:
    """The perceived cups where the robot perceived them (the head view at reset)."""
    marks = []
    for k, est in enumerate(getattr(session, "estimates", None) or []):
        if est is not None:
            h = float(est.height_m)
            marks.append({"index": k, "center_m": (np.asarray(est.position_m, float) + [0, 0, h / 2]).tolist(),
                          "axis_m": [0.0, 0.0, 1.0], "radius_m": float(getattr(est, "radius_m", 0.04)), "height_m": h})
    return marks


def true_cup_marks(scene, session) -> list[dict]:
    """Each perceived cup k at the true cup nearest to where it was perceived, as that cup is now (a
    lifted cup's mark goes with it); the true cup's size."""
    import pybullet as p

    poses = scene.cup_poses()
    marks = []
    for m in estimate_marks(session):
        j = int(np.argmin([np.linalg.norm(np.asarray(q["position_m"][:2]) - m["center_m"][:2]) for q in poses]))
        cup, pose = scene.cups[j], poses[j]
        axis = np.asarray(p.getMatrixFromQuaternion(pose["orientation_xyzw"])).reshape(3, 3)[:, 2]
        marks.append({"index": m["index"], "center_m": (pose["position_m"] + axis * cup.height_m / 2).tolist(),
                      "axis_m": axis.tolist(), "radius_m": float(cup.radius_m), "height_m": float(cup.height_m)})
    return marks


def cup_label_px(intrinsics: np.ndarray, world_T_camera: np.ndarray, mark: dict) -> tuple[int, int] | None:
    """Where a cup's label is drawn: the pixel of the cup's centre (half its height up its axis)."""
    return project_px(intrinsics, world_T_camera, mark["center_m"])


def draw_cup_marks(img: np.ndarray, intrinsics: np.ndarray, world_T_camera: np.ndarray, marks: list[dict],
                   probs=None, outlined: int | None = None, scale: float = 1.0, rgb: bool = False) -> None:
    """Each cup's index (and probability, where ``probs`` has it) on a tag of its bar's colour, centred
    on the cup; the ``outlined`` cup boxed in its colour. ``img`` is BGR (``rgb``: RGB)."""
    import cv2

    for m in marks:
        k = m["index"]
        bgr = CUP_COLORS_BGR[k % len(CUP_COLORS_BGR)]
        color = bgr[::-1] if rgb else bgr
        if k == outlined:
            c, axis = np.asarray(m["center_m"]), np.asarray(m["axis_m"])
            side = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
            side /= np.linalg.norm(side)
            other = np.cross(axis, side)
            r, half = m["radius_m"] + MARK_MARGIN_M, m["height_m"] / 2 + MARK_MARGIN_M
            ring = [c + s * half * axis + r * (np.cos(a) * side + np.sin(a) * other)
                    for s in (-1, 1) for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)]
            px = [q for q in (project_px(intrinsics, world_T_camera, q) for q in ring) if q is not None]
            if px:
                (x0, y0), (x1, y1) = np.min(px, axis=0), np.max(px, axis=0)
                cv2.rectangle(img, (int(x0) - 1, int(y0) - 1), (int(x1) + 1, int(y1) + 1), (20, 20, 20), 4)
                cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), color, 2)
        at = cup_label_px(intrinsics, world_T_camera, m)
        if at is None:
            continue
        text = f"{k}: {probs[k]:.2f}" if probs is not None and k < len(probs) else str(k)
        fs = 0.45 * scale
        (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, fs, 1)
        x0, y0 = at[0] - w // 2 - 3, at[1] - h // 2 - 3
        cv2.rectangle(img, (x0 - 1, y0 - 1), (x0 + w + 6, y0 + h + 6), (20, 20, 20), 1)
        cv2.rectangle(img, (x0, y0), (x0 + w + 5, y0 + h + 5), color, -1)
        cv2.putText(img, text, (x0 + 3, y0 + h + 2), cv2.FONT_HERSHEY_SIMPLEX, fs, (0, 0, 0), 1, cv2.LINE_AA)


class LookScene:
    """The trial's table as the pictures show it (see above): :meth:`sync` it to the simulation's
    state (:func:`robot_state`), then :meth:`render` a camera or the HMD's pair."""

    def __init__(self, config, seed: int):
        import dataclasses

        import pybullet as p

        from sim.camera import Lighting
        from sim.scene import TableScene

        self.scene = TableScene(dataclasses.replace(config, robot_visuals=LOOK_VISUALS))
        self.scene.reset(seed)
        self.lighting = Lighting()  # (fixed: the seeded lighting is the head camera's variety, not a look)
        c = self.scene.client
        for body, rgb in ((self.scene.table_id, TABLE_RGB), (self.scene.floor_tile_id, FLOOR_RGB),
                          *((leg, TABLE_LEG_RGB) for leg in self.scene.table_leg_ids)):
            p.changeVisualShape(body, -1, textureUniqueId=-1, rgbaColor=[*rgb, 1.0], physicsClientId=c)

    def sync(self, state: dict) -> None:
        import pybullet as p

        robot = self.scene.robot
        robot.set_base_pose(*state["base"])
        for name, q in state["joints"].items():
            p.resetJointState(robot.body_id, robot.joint_index[name], q, 0.0, physicsClientId=self.scene.client)
        for cup, (pos, orn) in zip(self.scene.cups, state["cups"]):
            p.resetBasePositionAndOrientation(cup.body_id, pos, orn, physicsClientId=self.scene.client)

    def render(self, camera, world_T_camera: np.ndarray) -> np.ndarray:
        from sim.camera import render

        return render(self.scene.client, camera, world_T_camera, self.lighting, segmentation=False)["rgb"]

    def hmd_poses(self) -> dict[str, np.ndarray]:
        """The HMD's eyes (``sim.scene.TableScene.hmd_stereo``'s: 64 mm apart about the head camera)."""
        from sim.scene import HMD_BASELINE_M

        world_T_camera = self.scene.robot.camera_pose()
        poses = {}
        for eye, sign in (("left", -1.0), ("right", 1.0)):
            T = world_T_camera.copy()
            T[:3, 3] += sign * HMD_BASELINE_M / 2 * world_T_camera[:3, 0]
            poses[eye] = T
        return poses

    def hmd_pair(self, state: dict | None = None) -> np.ndarray:
        """The HMD's two views side by side (RGB), each with the cups' marks of ``state``."""
        camera = self.scene.hmd_camera
        views = []
        for T in self.hmd_poses().values():
            view = np.ascontiguousarray(self.render(camera, T))
            if state is not None:
                draw_cup_marks(view, camera.intrinsics, T, state["marks"], state["probs"], state["outlined"], 0.9,
                               rgb=True)
            views.append(view)
        return np.concatenate(views, axis=1)

    def third_person(self, camera, world_T_camera: np.ndarray, state: dict | None = None, scale: float = 1.0,
                     ) -> np.ndarray:
        """The third-person camera's view (RGB) with the cups' marks of ``state``."""
        view = np.ascontiguousarray(self.render(camera, world_T_camera))
        if state is not None:  # (the index only: the cups are small here)
            draw_cup_marks(view, camera.intrinsics, world_T_camera, state["marks"], None, state["outlined"], scale,
                           rgb=True)
        return view

    def close(self) -> None:
        self.scene.close()


class VideoWriter:
    """The episode as a video, one frame every ``every_ticks`` control ticks (8: 30 fps of simulated time).

    Layout (960 x 600): left, a third-person view of the robot at the table (640 x 480: the base
    driving, the arm reaching, the grasp, the lift) with the mode, time and phase and each
    perceived cup's probability written above it; right, the robot's head view the estimator
    reads (at reset) with its current heatmap overlaid, over the user's hand (depth) view; under
    them, the per-cup probability bars against ``th_target`` and the events (commit, re-target,
    confirmation, close, lift). The probabilities come from ``log`` (the episode appends each
    estimate as it arrives); the heatmap is the callback's ``heat``."""

    def __init__(self, path: Path, trial: dict, log: EpisodeLog | None = None, mode: str = "",
                 th_target: float | None = None, every_ticks: int = 8):
        import cv2

        from sim.camera import PinholeCamera

        self.cv2, self.trial, self.every, self.path = cv2, trial, every_ticks, path
        self.log, self.mode, self.th_target = log, mode, th_target
        self.camera = PinholeCamera(*THIRD_PERSON_SIZE, THIRD_PERSON_FOV_V_DEG)
        self.world_T_camera = look_at(THIRD_PERSON_EYE_M, THIRD_PERSON_LOOK_M)
        self.writer = None
        self.look: LookScene | None = None  # the third-person view's scene (made at the first frame)
        self.n = 0
        self.reference: dict | None = None  # the head camera's first view: rgb, intrinsics, world_T_camera
        self.events: list[tuple[float, str]] = []
        self._goal = self._phase = None
        self._confirmed = False

    def __call__(self, scene, session, heat: np.ndarray | None) -> None:
        if self.reference is None:
            self.reference = scene.observe()
        self._note_events(float(scene.t_s), session)  # every tick: an event between two frames still shows
        self.n += 1
        if self.n % self.every:
            return
        self.write(self.compose(scene, session, heat))

    def compose(self, scene, session, heat: np.ndarray | None) -> np.ndarray:
        """One BGR frame of the layout above."""
        t = float(scene.t_s)
        probs = np.asarray(self.log.probs[-1], float) if self.log is not None and self.log.probs else None
        right = np.concatenate([self._head_view(session, heat, probs), self._hand_view(t)], axis=0)
        top = np.concatenate([self._third_person(scene, session, probs), right], axis=1)
        return np.ascontiguousarray(np.concatenate([top, self._strip(t, probs, top.shape[1])], axis=0))

    # ------------------------------------------------------------------ events
    def _note_events(self, t: float, session) -> None:
        """Commits, re-targets and the confirmation (from the session's goal), and the hand's phases."""
        decided = session.decided()  # (a goal is committed to when asked, its plan applied later: control.plan_clock)
        goal, confirmed = decided["goal"], decided["confirmed"]
        if confirmed and not self._confirmed:
            cup, grasp = decided["confirmed_goal"]
            moved = self._goal is not None and goal != self._goal  # the confirmation re-targeted the robot
            self.events.append((t, f"confirmation arrives: cup {cup} ({grasp})" + (", re-target" if moved else "")))
        elif goal is not None and goal != self._goal:
            kind = "commit" if self._goal is None and not confirmed else "re-target"
            self.events.append((t, f"{kind} -> cup {goal[0]} ({goal[1]})"))
        if session.phase != self._phase and session.phase in PHASE_EVENTS:
            text = PHASE_EVENTS[session.phase] or f"failed: {session.message}"[:60]
            self.events.append((t, text))
        self._confirmed, self._goal, self._phase = confirmed, goal, session.phase

    # ------------------------------------------------------------------ panels
    def _marks(self, img: np.ndarray, intrinsics: np.ndarray, world_T_camera: np.ndarray, marks: list[dict],
               session, probs: np.ndarray | None, scale: float) -> None:
        draw_cup_marks(img, intrinsics, world_T_camera, marks, probs, outlined_cup(session, probs), scale)

    def _title(self, img: np.ndarray, text: str) -> None:
        img[:TITLE_BAR_PX] = (0.35 * img[:TITLE_BAR_PX]).astype(np.uint8)
        self.cv2.putText(img, text, (6, TITLE_BAR_PX - 6), self.cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                         self.cv2.LINE_AA)

    def _third_person(self, scene, session, probs: np.ndarray | None) -> np.ndarray:
        cv2 = self.cv2
        if self.look is None:
            self.look = LookScene(scene.config, scene.seed)
        self.look.sync(robot_state(scene))
        img = np.ascontiguousarray(self.look.render(self.camera, self.world_T_camera)[..., ::-1])
        draw_cup_marks(img, self.camera.intrinsics, self.world_T_camera, true_cup_marks(scene, session), None,
                       outlined_cup(session, probs), 1.2)  # (the index only: small cups; the bars say the rest)
        phase = session.phase
        cv2.rectangle(img, (0, 0), (img.shape[1], 30), (40, 40, 40), -1)
        head = f"{self.mode}   t {scene.t_s:5.2f} s   phase:"
        _text(cv2, img, head, (8, 21), 0.6)
        x = 16 + cv2.getTextSize(head, cv2.FONT_HERSHEY_SIMPLEX, 0.6, 1)[0][0]
        cv2.rectangle(img, (x, 6), (x + 110, 26), _bgr(PHASE_COLORS.get(phase, "#dddddd")), -1)
        cv2.putText(img, phase, (x + 6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        recent = [text for t, text in self.events if scene.t_s - t <= EVENT_BANNER_S]
        if recent:
            _text(cv2, img, recent[-1].upper(), (12, img.shape[0] - 16), 0.8, (60, 230, 255), 2, outline=True)
        return img

    def _head_view(self, session, heat: np.ndarray | None, probs: np.ndarray | None) -> np.ndarray:
        cv2, ref = self.cv2, self.reference
        view = ref["rgb"].astype(np.float32)
        if heat is not None:
            hm = cv2.resize(heat / max(float(heat.max()), 1e-9), (view.shape[1], view.shape[0]))
            view = 0.6 * view + 0.4 * cv2.applyColorMap((hm * 255).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
        h, w = view.shape[:2]
        img = np.ascontiguousarray(cv2.resize(view.astype(np.uint8), SIDE_SIZE, interpolation=cv2.INTER_NEAREST)[..., ::-1])
        k = np.diag([SIDE_SIZE[0] / w, SIDE_SIZE[1] / h, 1.0]) @ ref["intrinsics"]  # pixels of the enlarged view
        self._marks(img, k, ref["world_T_camera"], estimate_marks(session), session, probs, 1.0)
        self._title(img, "robot head view (at reset)" + (" + IEN heatmap" if heat is not None else ""))
        return img

    def _hand_view(self, t: float) -> np.ndarray:
        """The user's hand (depth) frame being shown at ``t`` (the user's side, before the channel)."""
        cv2, trial = self.cv2, self.trial
        k = min(int(t * float(trial["fps"])), len(trial["t_s"]) - 1)
        mm = trial["hand_depth_mm"][k].astype(np.float32)
        # a colour ramp over the hand's range (about 0.3-0.6 m from the head-mounted camera) sets the
        # hand off from the table under it, which a grey ramp over the whole range does not; no return is black
        near = np.clip((HAND_FAR_MM - mm) / (HAND_FAR_MM - HAND_NEAR_MM), 0, 1)
        img = cv2.applyColorMap((near * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        img[mm <= 0] = 0
        img = cv2.resize(img, SIDE_SIZE, interpolation=cv2.INTER_NEAREST)
        self._title(img, f"user's hand (depth), frame {k + 1}/{len(trial['t_s'])}")
        return img

    def _strip(self, t: float, probs: np.ndarray | None, width: int) -> np.ndarray:
        """Per-cup probability bars (the threshold marked) on the left, the latest events on the right."""
        cv2 = self.cv2
        img = np.full((STRIP_HEIGHT, width, 3), 30, np.uint8)
        x0, bar_w = 80, 300
        if probs is None:
            _text(cv2, img, "no estimate" + (" (this mode reads no hand frames)" if self.mode in ("reactive", "oracle")
                                             else " yet"), (10, 24), 0.5)
        else:
            frame = self.log.frames[-1]
            _text(cv2, img, f"per-cup probability (hand frame {frame}, arrived {self.log.t_s[-1]:.2f} s)", (10, 18), 0.45)
            for i, p in enumerate(probs[:4]):
                y = 26 + 20 * i
                color = CUP_COLORS_BGR[i % len(CUP_COLORS_BGR)]
                _text(cv2, img, f"cup {i}", (10, y + 13), 0.45, color)
                cv2.rectangle(img, (x0, y), (x0 + bar_w, y + 15), (70, 70, 70), -1)
                cv2.rectangle(img, (x0, y), (x0 + int(bar_w * float(p)), y + 15), color, -1)
                _text(cv2, img, f"{p:.2f}", (x0 + bar_w + 8, y + 13), 0.45)
            if self.th_target is not None:
                xt = x0 + int(bar_w * self.th_target)
                cv2.line(img, (xt, 22), (xt, 26 + 20 * min(len(probs), 4)), (255, 255, 255), 1)
                _text(cv2, img, f"th {self.th_target:.2f}", (xt - 20, STRIP_HEIGHT - 6), 0.4)
        _text(cv2, img, "events", (480, 18), 0.45)
        for j, (te, text) in enumerate(self.events[-5:]):
            _text(cv2, img, f"{te:5.2f} s  {text}", (480, 38 + 18 * j), 0.45,
                  (60, 230, 255) if t - te <= EVENT_BANNER_S else (220, 220, 220))
        return img

    def write(self, frame: np.ndarray) -> None:
        cv2 = self.cv2
        if self.writer is None:
            h, w = frame.shape[:2]
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (w, h))
            if not self.writer.isOpened():
                raise PickupError(f"--video {self.path}: cannot open a video writer there")
        self.writer.write(frame)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
        if self.look is not None:
            self.look.close()
            self.look = None
