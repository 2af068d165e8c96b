"""The live console's gaze stream: the HMD eye tracker's samples played beside the hand frames
(``scenarios.live --gaze FILE.csv``, or a recording's own gaze), to the estimator and to the page.

* **The stream.** ``--gaze FILE.csv`` is read by ``sim.gaze_import`` (Pupil's ``gaze_positions.csv``
  or the plain ``t_s,x_px,y_px,confidence`` CSV, ``--gaze-format``, ``--gaze-offset-s``,
  ``--gaze-min-confidence`` as on ``sim.import_frames``): one ``sim.recording.GazeTrack`` per trial on
  that trial's clock (file time + offset; frame 0 at 0 s), checked against the trial's hand frames
  (a camera's: from 0 s on) before any work. It replaces a recording's own gaze; without
  ``--gaze`` a recording's own gaze (``sim.record`` makes one) is played the same way.
* **Played at its own pace.** :class:`GazeFeed` wraps the trial's hand feed: each poll at trial time
  ``now`` (wall seconds since the trial's t = 0, ``scenarios.live_episode.run_paced``) releases the
  samples whose own time stamps have come (``t <= now``, or up to the stamp of a camera frame that
  arrived while the poll began) as one ``("gaze", samples)`` message, ahead of the hand feed's
  messages of that poll. Samples stamped before t = 0 (a tracker runs before the reach) come with
  the first poll.
* **To the estimator.** :class:`GazeArrivals` (the episode's) keeps what has been released; a hand
  frame stamped ``t_k`` takes the released samples after the previous frame's stamp and up to ``t_k``
  (:meth:`GazeArrivals.for_frame`), each sample once: exactly ``intent.gaze.gaze_for_frame`` on the
  trial's frames, the samples ``scenarios.pickup --recordings`` gives the same frame of the recording
  (or of a camera trial's ``--save``), so the simulated timeline is that of the replay.
* **To the page.** The latest valid released sample (:meth:`GazeArrivals.latest`) as a point of one
  HMD eye's image, normalised to 0..1 edge to edge: the recording's robot-image pixel mapped back by
  ``sim.gaze.hmd_to_robot_px``'s scale (the HMD shows the head camera's view with its field of view,
  so the normalised point is the same in both images); the page draws it on both eyes of the pair.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenarios.config import PickupError
from sim.recording import GazeTrack


@dataclass
class GazeOptions:
    """``--gaze FILE.csv`` and its flags (``sim.import_frames``'s names)."""

    path: Path
    fmt: str | None = None  # None: told from the header
    offset_s: float = 0.0  # added to the file's times (hand-clock time minus tracker-clock time)
    min_confidence: float | None = None  # None: sim.gaze_import.DEFAULT_MIN_CONFIDENCE of the format


def gaze_tracks(gaze: GazeOptions, source) -> list[GazeTrack] | GazeTrack:
    """The file as each recording trial's track (a list), or a camera's one track (from 0 s on),
    every check of ``sim.gaze_import`` done now: PickupError, one line naming the file and the problem."""
    from scenarios.episode import scene_config_from_trial
    from sim.gaze_import import GazeFileError, import_gaze, read_rows
    from sim.scene import SceneConfig

    try:
        read_rows(gaze.path, gaze.fmt)  # (the file's own faults first, whatever the source)
    except GazeFileError as exc:
        raise PickupError(str(exc)) from None
    if source.kind == "camera":
        sc = SceneConfig()  # (a camera's trials: scenarios.live_sources.scene_trial's scene)
        try:
            return import_gaze(gaze.path, (sc.hmd_width, sc.hmd_height), (sc.image_width, sc.image_height),
                               np.array([0.0, np.inf]), gaze.fmt, gaze.offset_s, gaze.min_confidence)
        except GazeFileError as exc:  # (a camera's frames have no end yet)
            raise PickupError(str(exc).replace("frames 0.000..inf s", "a camera's frames from 0 s on")) from None
    tracks = []
    for trial, file in zip(source.trials, source.files):
        sc = scene_config_from_trial(trial)
        h, w = np.asarray(trial["robot_rgb"]).shape[:2]
        try:
            tracks.append(import_gaze(gaze.path, (sc.hmd_width, sc.hmd_height), (w, h), np.asarray(trial["t_s"], float),
                                      gaze.fmt, gaze.offset_s, gaze.min_confidence))
        except GazeFileError as exc:
            raise PickupError(f"{exc}" + (f" (recording {file.name})" if len(source.files) > 1 else "")) from None
    return tracks


def summary_line(gaze: GazeOptions, tracks) -> str:
    track = tracks[0] if isinstance(tracks, list) else tracks
    st = track.style
    return (f"gaze: {gaze.path} ({st['source']}, {st['samples_in_file']} samples, {int(track.valid.sum())} valid, "
            f"offset {gaze.offset_s:g} s), played from each trial's t = 0")


class GazeFeed:
    """A trial's hand feed with its gaze stream beside it (the module doc): ``poll(now_s)`` releases
    the samples stamped up to ``now_s`` first, as one ``(t_last, ("gaze", GazeTrack))`` message."""

    def __init__(self, inner, track: GazeTrack):
        self.inner, self.track = inner, track
        self.t = np.asarray(track.t_s, float)
        self.released = 0

    def start(self, t0_wall: float) -> None:
        self.inner.start(t0_wall)

    def poll(self, now_s: float) -> list[tuple[float, tuple]]:
        hand = self.inner.poll(now_s)
        # (a camera's frame stamped after now_s -- it arrived while this poll began -- has the samples
        # up to its stamp: they too have come by the wall clock, and its recording gives it them)
        until = max([now_s] + [t for t, m in hand if m[0] == "frame"])
        n = int(np.searchsorted(self.t, until, side="right"))
        out = []
        if n > self.released:
            lo, self.released = self.released, n
            chunk = GazeTrack(self.t[lo:n], np.asarray(self.track.px)[lo:n], np.asarray(self.track.valid)[lo:n],
                              self.track.style)
            out.append((float(self.t[n - 1]), ("gaze", chunk)))
        return out + hand

    def confirm(self, now_s: float) -> bool:
        return self.inner.confirm(now_s)

    def close(self) -> None:
        self.inner.close()


class GazeArrivals:
    """The gaze samples released so far in a trial: what the user side holds (the module doc)."""

    def __init__(self, robot_size: tuple[int, int], style: dict | None = None):
        self.robot_size = (int(robot_size[0]), int(robot_size[1]))
        self.style = style
        self.t: list[float] = []
        self.px: list[np.ndarray] = []
        self.valid: list[bool] = []
        self.given = 0  # samples handed to the estimator so far
        self.last_valid: int | None = None

    def add(self, chunk: GazeTrack) -> None:
        valid = np.asarray(chunk.valid, bool)
        for t, p, v in zip(np.asarray(chunk.t_s, float).tolist(), np.asarray(chunk.px, float), valid.tolist()):
            self.t.append(t)
            self.px.append(p)
            self.valid.append(v)
            if v:
                self.last_valid = len(self.t) - 1

    def for_frame(self, t_frame: float) -> GazeTrack:
        """The released samples after the previous frame's and up to ``t_frame`` (each once)."""
        hi = int(np.searchsorted(np.asarray(self.t), float(t_frame), side="right"))
        lo, self.given = self.given, max(self.given, hi)
        sl = slice(lo, max(lo, hi))
        px = np.asarray(self.px[sl], float).reshape(-1, 2)
        return GazeTrack(np.asarray(self.t[sl], float), px, np.asarray(self.valid[sl], bool), self.style or {})

    def latest(self, now_s: float) -> dict | None:
        """The latest valid sample as the page draws it: ``u, v`` the point in one HMD eye's image,
        0..1 edge to edge (left/top 0); ``px`` the robot-image pixel; ``t_s`` its stamp, ``age_s``."""
        if self.last_valid is None:
            return None
        x, y = (float(c) for c in self.px[self.last_valid])
        w, h = self.robot_size
        t = self.t[self.last_valid]
        return {"u": round((x + 0.5) / w, 5), "v": round((y + 0.5) / h, 5), "px": [round(x, 2), round(y, 2)],
                "t_s": round(t, 3), "age_s": round(max(now_s - t, 0.0), 3)}

    def report(self) -> dict:
        return {"samples_released": len(self.t), "valid_released": int(sum(self.valid)), "to_estimator": self.given}
