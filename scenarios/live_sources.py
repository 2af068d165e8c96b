"""Where the live session's hand frames come from (``--source SPEC`` of ``scenarios.live``).

* ``FILE.npz`` / ``DIR``: recordings (``docs/recording-format.md``) played as if live: each frame is
  released when the trial's clock reaches its own time stamp, the confirmation at the reach's
  end (``scenarios.episode.reach_end_s``), as ``scenarios.pickup --recordings`` sends them.
* ``realsense``: an Intel RealSense D435 through ``pyrealsense2`` (depth 640 x 480 z16 at 30 fps, colour
  aligned to it), brought to the recordings' geometry (``sim.hand_camera``: 80 x 60, fx = fy = 48 px,
  cx = 39.5, cy = 29.5) by nearest-neighbour sampling (:func:`hand_geometry_index`); for the
  nominal intrinsics (fx = fy = 384, cx = 319.5, cy = 239.5) that is exactly
  ``sim.hand_camera.resize_depth_mm``.
* ``webcam[:N]``: OpenCV camera N (default 0), colour only, area-resized to 80 x 60; the IEN's
  rgb-hand checkpoints extract the hand themselves (``sim.hand_extraction``), and a saved trial's
  ``hand_mask`` is ``extract_hand`` of each frame.

A camera has no reach end: the user confirms a cup on the page. Its trials are fresh scenes
(``scene_seed`` = ``--seed`` + trial). Bad input is a :class:`scenarios.config.PickupError`.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from pathlib import Path

import numpy as np

from scenarios.config import PickupError
from scenarios.episode import reach_end_s
from sim.hand_camera import D435_NATIVE_FOCAL_PX, D435_NATIVE_HEIGHT, D435_NATIVE_WIDTH, HandCameraConfig

LIVE_EXTRA = 'pip install -e ".[live]"'
CAMERA_FPS = 30.0


def parse_source(spec: str, seed: int = 0):
    """The source named by ``--source``; PickupError naming what is wrong."""
    if spec == "realsense":
        return CameraSource(RealSenseCamera(), seed)
    if spec == "webcam" or spec.startswith("webcam:"):
        index = spec.partition(":")[2] or "0"
        if not index.isdigit():
            raise PickupError(f"--source {spec}: webcam:N takes a camera number, got {index!r}")
        return CameraSource(WebcamCamera(int(index)), seed)
    path = Path(spec)
    if path.suffix == ".npz" or path.is_dir():
        return RecordingSource(path)
    raise PickupError(f"--source {spec}: unknown source (realsense, webcam[:N], a recording FILE.npz or a DIR of them)")


# ----------------------------------------------------------------------------- recordings
class RecordingSource:
    """Recorded trials played as if live (all read and checked before the session starts)."""

    kind = "recording"
    has_reach_end = True

    def __init__(self, path: Path):
        from sim.recording import RecordingError, load_trial

        if path.is_dir():
            files = sorted(path.glob("*.npz"))
            if not files:
                raise PickupError(f"--source {path}: no .npz recordings in this folder")
        elif path.is_file():
            files = [path]
        else:
            raise PickupError(f"--source {path}: no such recording file or folder")
        self.trials = []
        for f in files:
            try:
                self.trials.append(load_trial(f))
            except (RecordingError, OSError) as exc:
                raise PickupError(f"--source: {exc}") from None
        self.files = files

    def n_trials(self, asked: int | None) -> int:
        return len(self.trials) if asked is None else min(asked, len(self.trials))

    def trial(self, i: int) -> dict:
        return self.trials[i]

    def feed(self, trial: dict) -> RecordingFeed:
        return RecordingFeed(trial)

    def close(self) -> None:
        pass


class RecordingFeed:
    """A recording's messages, released when the trial's clock reaches each one's time stamp, in
    the order ``scenarios.episode`` sends them (a frame and the confirmation at the same
    instant: the frame first)."""

    def __init__(self, trial: dict):
        t = np.asarray(trial["t_s"], float)
        out = [(float(t[k]), ("frame", k)) for k in range(len(t))]
        out.append((reach_end_s(trial), ("confirm",)))
        self.pending = sorted(out, key=lambda m: m[0])
        self.fps = float(trial["fps"])

    def start(self, t0_wall: float) -> None:
        pass

    def poll(self, now_s: float) -> list[tuple[float, tuple]]:
        n = 0
        while n < len(self.pending) and self.pending[n][0] <= now_s:
            n += 1
        out, self.pending = self.pending[:n], self.pending[n:]
        return out

    def confirm(self, now_s: float) -> bool:
        return False  # (a recording confirms at its reach's end)

    def close(self) -> None:
        pass


# ----------------------------------------------------------------------------- cameras
def hand_geometry_index(width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                        out: HandCameraConfig | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, valid) sampling a ``width`` x ``height`` image of intrinsics (fx, fy, cx, cy) at the
    hand camera's geometry (nearest neighbour, OpenCV's INTER_NEAREST convention: for the nominal
    D435 intrinsics ``sim.hand_camera.resize_depth_mm`` exactly); pixels outside the device's view: invalid."""
    out = out or HandCameraConfig()
    k = out.intrinsics
    u = np.arange(out.width, dtype=float)
    v = np.arange(out.height, dtype=float)
    cols = np.floor(cx + (u - k[0, 2] - 0.5) * fx / k[0, 0] + 0.5).astype(int)
    rows = np.floor(cy + (v - k[1, 2] - 0.5) * fy / k[1, 1] + 0.5).astype(int)
    valid = (rows[:, None] >= 0) & (rows[:, None] < height) & (cols[None, :] >= 0) & (cols[None, :] < width)
    return np.clip(rows, 0, height - 1), np.clip(cols, 0, width - 1), valid


def to_hand_geometry(image: np.ndarray, index: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    rows, cols, valid = index
    out = image[rows[:, None], cols[None, :]]
    out[~valid] = 0
    return out


class RealSenseCamera:
    """A D435 through pyrealsense2: depth (mm) and aligned colour in the hand camera's geometry."""

    name = "realsense"
    modalities = ("depth", "rgb")

    def __init__(self):
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise PickupError(f"--source realsense needs pyrealsense2, which is not installed: {LIVE_EXTRA} "
                              "(pyrealsense2 comes separately: pip install pyrealsense2)") from None
        self.rs = rs
        if not len(rs.context().query_devices()):
            raise PickupError("--source realsense: no RealSense device is connected")
        self.pipeline = rs.pipeline()
        config = rs.config()
        config.enable_stream(rs.stream.depth, D435_NATIVE_WIDTH, D435_NATIVE_HEIGHT, rs.format.z16, int(CAMERA_FPS))
        config.enable_stream(rs.stream.color, D435_NATIVE_WIDTH, D435_NATIVE_HEIGHT, rs.format.rgb8, int(CAMERA_FPS))
        try:
            profile = self.pipeline.start(config)
        except RuntimeError as exc:
            raise PickupError(f"--source realsense: the camera does not open ({exc})") from None
        self.mm_per_unit = profile.get_device().first_depth_sensor().get_depth_scale() * 1000.0
        intr = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        self.index = hand_geometry_index(intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy)
        self.focal_ratio = intr.fx / D435_NATIVE_FOCAL_PX
        self.align = rs.align(rs.stream.depth)

    def read(self) -> tuple[np.ndarray, np.ndarray] | None:
        try:
            frames = self.align.process(self.pipeline.wait_for_frames(1000))
        except RuntimeError:  # (no frame within 1 s: the reading thread tries again)
            return None
        depth, color = frames.get_depth_frame(), frames.get_color_frame()
        if not depth:
            return None
        mm = np.rint(np.asanyarray(depth.get_data()).astype(np.float32) * self.mm_per_unit)
        mm = to_hand_geometry(np.clip(mm, 0, 65535).astype(np.uint16), self.index)
        rgb = to_hand_geometry(np.asanyarray(color.get_data()), self.index) if color else \
            np.zeros((*mm.shape, 3), np.uint8)
        return mm, rgb

    def close(self) -> None:
        self.pipeline.stop()


class WebcamCamera:
    """An OpenCV camera: colour only (depth reads as no return)."""

    modalities = ("rgb",)

    def __init__(self, index: int):
        import cv2

        self.cv2, self.name = cv2, f"webcam:{index}"
        logging = cv2.utils.logging
        level = logging.getLogLevel()
        logging.setLogLevel(logging.LOG_LEVEL_SILENT)  # (a camera that does not open: our one line, not OpenCV's)
        try:
            self.cap = cv2.VideoCapture(index)
            ok = self.cap.isOpened() and self.cap.read()[0]
        finally:
            logging.setLogLevel(level)
        if not ok:
            self.cap.release()
            raise PickupError(f"--source webcam:{index}: camera {index} does not open (no such device, or it is busy)")
        self.cap.set(cv2.CAP_PROP_FPS, CAMERA_FPS)
        self.size = HandCameraConfig()

    def read(self) -> tuple[np.ndarray, np.ndarray] | None:
        ok, bgr = self.cap.read()
        if not ok:
            return None
        rgb = self.cv2.resize(self.cv2.cvtColor(bgr, self.cv2.COLOR_BGR2RGB), (self.size.width, self.size.height),
                              interpolation=self.cv2.INTER_AREA)
        return np.zeros(rgb.shape[:2], np.uint16), rgb

    def close(self) -> None:
        self.cap.release()


class CameraSource:
    """A live camera: fresh scenes, frames as they come, the confirmation from the page."""

    kind = "camera"
    has_reach_end = False

    def __init__(self, camera, seed: int):
        self.camera, self.seed = camera, seed
        self.fps = CAMERA_FPS

    def n_trials(self, asked: int | None) -> int | None:
        return asked  # None: until the session is stopped

    def trial(self, i: int) -> dict:
        return scene_trial(self.seed + i, i)

    def feed(self, trial: dict) -> CameraFeed:
        return CameraFeed(self.camera, trial)

    def close(self) -> None:
        self.camera.close()


class CameraFeed:
    """Frames read on a thread from the trial's t = 0 on, each stamped when it arrived; stored in
    the trial (``hand_depth_mm``, ``hand_rgb``, ``t_s`` lists) for the episode and for ``--save``."""

    def __init__(self, camera, trial: dict):
        self.camera, self.trial = camera, trial
        self.frames: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self.confirm_at: float | None = None
        self.thread = None

    def start(self, t0_wall: float) -> None:
        self.t0 = t0_wall
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        while not self.stop.is_set():
            got = self.camera.read()
            if got is not None:
                self.frames.put((time.perf_counter() - self.t0, got))

    def poll(self, now_s: float) -> list[tuple[float, tuple]]:
        out = []
        while not self.frames.empty():
            t, (mm, rgb) = self.frames.get_nowait()
            if self.trial["t_s"] and t <= self.trial["t_s"][-1]:
                continue
            k = len(self.trial["t_s"])
            self.trial["hand_depth_mm"].append(mm)
            self.trial["hand_rgb"].append(rgb)
            self.trial["t_s"].append(t)
            out.append((t, ("frame", k)))
        if self.confirm_at is not None and self.trial["t_s"]:
            # the confirmation leaves with the last frame the user saw (so a saved trial replays it)
            out.append((max(self.trial["t_s"][-1], 0.0), ("confirm",)))
            self.confirm_at = None
        return out

    def confirm(self, now_s: float) -> bool:
        self.confirm_at = now_s
        return True

    def close(self) -> None:
        self.stop.set()
        if self.thread is not None:
            self.thread.join(timeout=2)


def scene_trial(scene_seed: int, trial_index: int, n_cups: int = 3) -> dict:
    """A live trial's robot side, in the recording format (``sim.import_frames``'s fields), its
    hand frames still to come: a fresh scene of ``scene_seed``; the target is set when the user
    confirms (``LiveEpisode.set_target``)."""
    from sim.recording import robot_view_fields
    from sim.scene import SceneConfig, TableScene
    from sim.user import UserStyle, room_T_hand_camera

    scene = TableScene(SceneConfig(n_cups=n_cups))
    try:
        obs = scene.reset(scene_seed)
        style = UserStyle(name="live")
        return {
            "hand_depth_mm": [], "hand_rgb": [], "t_s": [], "fps": CAMERA_FPS,
            "hand_intrinsics": HandCameraConfig().intrinsics, "room_T_hand_camera": room_T_hand_camera(style),
            **robot_view_fields(obs, scene.cups),
            "target_index": 0, "grasp_type": "wrap", "perceived_target_m": np.zeros(3),
            "user_style": style.to_json(), "seed": int(scene_seed), "trial_index": int(trial_index),
            "scene_seed": int(scene_seed), "source": "import", "hand_mask_source": "none",
            "layout": "random", "scene_json": scene.scene_json(obs), "grip_center_m": np.zeros((0, 3)),
        }
    finally:
        scene.close()


def recording_of(trial: dict) -> dict:
    """A live camera trial as a recording (``sim.recording.save_trial``): the frames up to the
    confirmation, no kinematics (zeros: its reach ends with its last frame, as an import's)."""
    from sim.hand_extraction import extract_hand

    t = np.asarray(trial["t_s"], float)
    if not len(t):
        raise PickupError("--save: the trial has no hand frame")
    sent = trial.get("confirmation_sent_s", t[-1])
    n = int(np.searchsorted(t, sent + 1e-9, side="right")) or len(t)
    rgb = np.stack(trial["hand_rgb"][:n]).astype(np.uint8)
    has_rgb = bool(rgb.any())
    zeros3 = np.zeros((n, 3))
    out = {k: v for k, v in trial.items() if k not in ("confirmation_sent_s",)}
    if trial.get("gaze") is not None:  # (--gaze: the samples the user side had by the last frame kept)
        out["gaze"] = gaze_until(trial["gaze"], float(t[:n][0]), float(t[n - 1]))
    out.update(hand_depth_mm=np.stack(trial["hand_depth_mm"][:n]).astype(np.uint16), hand_rgb=rgb,
               hand_mask=np.stack([extract_hand(f) for f in rgb]) if has_rgb else np.zeros(rgb.shape[:3], bool),
               hand_mask_source="extracted" if has_rgb else "none", t_s=t[:n], grip_center_m=zeros3,
               wrist_position_m=zeros3, grip_aperture_m=np.zeros(n), wrist_roll_rad=np.zeros(n),
               fps=float(trial["fps"]) if math.isfinite(trial["fps"]) else CAMERA_FPS)
    return out


def gaze_until(track, t_first: float, t_last: float):
    """A camera trial's gaze stream as its recording keeps it: the samples stamped up to ``t_last``
    (the last frame kept), None when none of them reaches ``t_first`` (no overlap with the frames)."""
    from sim.recording import GazeTrack

    t = np.asarray(track.t_s, float)
    n = int(np.searchsorted(t, t_last, side="right"))
    if n == 0 or t[n - 1] < t_first:
        return None
    return GazeTrack(t[:n], np.asarray(track.px)[:n], np.asarray(track.valid)[:n], track.style)
