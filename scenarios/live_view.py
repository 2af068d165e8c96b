"""What the live page shows, made in the simulation's thread: the state and the images.

:class:`LiveView` is called after each control tick (``scenarios.live_episode.run_paced``'s
``on_tick``). It keeps the episode's events (``scenarios.live_events``), publishes the state to
the :class:`scenarios.live_server.LiveHub` about 10 times a second of wall time, and -- only while a
page watches -- has the images made ``view_fps`` times a second: the HMD's stereo pair side by side
(what the operator looks at; the page draws the latest valid gaze point on it from the state's
``gaze``), a third-person view of the robot (``scenarios.media``'s camera, at
320 x 240; both in a ``scenarios.media.LookScene``: TIAGo's visual meshes, each perceived cup's
index and probability on it, the outlined cup) and the user's hand view. Rendering costs the
simulation's thread time (TinyRenderer: about 0.2 s an update here), so it runs in a second process (``scenarios.live_render``), paced by
wall time; without one the view renders here and the simulation waits for it.
"""

from __future__ import annotations

import numpy as np

from scenarios.live_events import EventTracker
from scenarios.media import (
    HAND_FAR_MM,
    HAND_NEAR_MM,
    THIRD_PERSON_EYE_M,
    THIRD_PERSON_FOV_V_DEG,
    THIRD_PERSON_LOOK_M,
    LookScene,
    look_at,
    robot_state,
)

STATE_EVERY_S = 0.1
THIRD_PERSON_VIEW = (320, 240)


def hand_view(depth_mm: np.ndarray | None, rgb: np.ndarray | None, size=(240, 180)) -> np.ndarray:
    """The hand frame as the page shows it (RGB): depth as a colour ramp over the hand's range,
    else the colour frame."""
    import cv2

    if depth_mm is not None and np.any(depth_mm):
        mm = np.asarray(depth_mm, np.float32)
        near = np.clip((HAND_FAR_MM - mm) / (HAND_FAR_MM - HAND_NEAR_MM), 0, 1)
        img = cv2.applyColorMap((near * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1].copy()
        img[mm <= 0] = 0
    elif rgb is not None:
        img = np.asarray(rgb, np.uint8)
    else:
        img = np.zeros((60, 80, 3), np.uint8)
    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST)


class LiveView:
    """The page's view of one episode (``hub``: where it publishes)."""

    def __init__(self, hub, episode, trial: dict, meter, view_fps: float, base_state: dict, clock, renderer=None):
        from sim.camera import PinholeCamera

        self.hub, self.episode, self.trial, self.meter = hub, episode, trial, meter
        self.view_every_s = 1.0 / view_fps if view_fps > 0 else float("inf")
        self.base, self.clock, self.renderer = base_state, clock, renderer
        self.events = EventTracker()
        self.probs: list[float] | None = None
        self.frame_k = 0
        self.lag_frames = 0.0
        self.next_state = self.next_view = 0.0
        self.camera = PinholeCamera(*THIRD_PERSON_VIEW, THIRD_PERSON_FOV_V_DEG)
        self.world_T_camera = look_at(THIRD_PERSON_EYE_M, THIRD_PERSON_LOOK_M)
        self.look = None  # (images made here, without a render process: their LookScene)
        hub.frames_expected = True  # (a page's first request waits for this trial's first frames)

    def estimate(self, k: int, arrival_s: float, probs) -> None:
        self.probs = [round(float(p), 4) for p in probs]
        self.frame_k = k + 1

    def __call__(self, now_s: float, lag_s: float) -> None:
        ep = self.episode
        session = ep.session
        if session is not None:
            self.events.update(float(ep.scene.t_s), session)
        self.lag_frames = self.meter.lag_frames_now(lag_s)
        wall = self.clock()
        if wall >= self.next_state:
            self.next_state = wall + STATE_EVERY_S
            self.hub.publish(self.state(now_s))
        if self.renderer is not None:
            done = self.renderer.collect()
            if done:
                self.hub.publish_jpegs(done)
        if self.hub.watching() and wall >= self.next_view:
            self.next_view = wall + self.view_every_s
            if self.renderer is None:  # (rendered here: the simulation waits for it)
                self.hub.publish_images(self.images(now_s))
                self.next_view = max(self.next_view, self.clock() + 0.5 * self.view_every_s)
            else:
                self.renderer.request(self.look_state(), self.hand(now_s))

    def state(self, now_s: float) -> dict:
        ep = self.episode
        session = ep.session
        t = float(ep.scene.t_s)
        return {**self.base, "status": "running", "t_s": round(t, 3), "wall_s": round(now_s, 3),
                "phase": session.phase if session is not None else "idle",
                "probs": self.probs, "frame": self.frame_k,
                "lag_frames": round(self.lag_frames, 2), "behind": self.lag_frames > 1.0,
                "frame_to_command_ms": round(1000 * self.meter.frame_to_command_s[-1], 1)
                if self.meter.frame_to_command_s else None,
                "events": [[round(te, 2), kind, text] for te, kind, text in self.events.events[-12:]],
                "n_perceived": len(ep.percept.cup_bboxes_px) if getattr(ep, "percept", None) is not None else 0,
                # the latest valid gaze sample released (scenarios.live_gaze), drawn on the HMD view
                "gaze": ep.gaze.latest(now_s) if getattr(ep, "gaze", None) is not None else None,
                "gaze_stream": getattr(ep, "gaze", None) is not None}

    def look_state(self) -> dict:
        """The robot, the cups and the cups' marks now (``scenarios.media.robot_state``)."""
        ep = self.episode
        return robot_state(ep.scene, ep.session, self.probs)

    def images(self, now_s: float) -> dict[str, np.ndarray]:
        """The page's images made here (no render process): a LookScene of this thread's own."""
        scene = self.episode.scene
        if self.look is None:
            self.look = LookScene(scene.config, scene.seed)
        state = self.look_state()
        self.look.sync(state)
        return {"hmd": self.look.hmd_pair(state), "third": self.look.third_person(self.camera, self.world_T_camera,
                                                                                  state, 0.8),
                "hand": self.hand(now_s)}

    def close(self) -> None:
        if self.look is not None:
            self.look.close()
            self.look = None

    def __del__(self):  # (the trial's view goes with its episode: its LookScene's client too)
        try:
            self.close()
        except Exception:
            pass

    def hand(self, now_s: float) -> np.ndarray:
        """The hand frame the user's side shows at ``now_s``."""
        t = self.trial["t_s"]
        k = int(np.searchsorted(np.asarray(t, float), now_s, side="right")) - 1 if len(t) else -1
        return hand_view(self.trial["hand_depth_mm"][k], self.trial["hand_rgb"][k]) if k >= 0 else hand_view(None, None)
