"""``--video``: the third-person view beside the head and hand views, with the phase, the
per-cup probabilities and the events drawn; written on a real scene with a stand-in session."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from scenarios.media import EpisodeLog, VideoWriter, look_at, project_px


def fake_trial(n_frames: int = 60) -> dict:
    rng = np.random.default_rng(0)
    return {"fps": 30.0, "t_s": np.arange(n_frames) / 30.0,
            "hand_depth_mm": rng.integers(300, 1500, (n_frames, 60, 80)).astype(np.uint16)}


@pytest.fixture(scope="module")
def scene():
    from sim.scene import SceneConfig, TableScene

    with TableScene(SceneConfig(n_cups=2)) as s:
        s.reset(0)
        yield s


def test_video_of_a_few_ticks_opens_and_is_at_least_480_tall(scene, tmp_path):
    path = tmp_path / "episode.mp4"
    estimates = [SimpleNamespace(position_m=np.asarray(c.position_m), height_m=c.height_m) for c in scene.cups]
    session = SimpleNamespace(phase="idle", goal=None, confirmed=False, confirmed_goal=None, estimates=estimates,
                              message="")
    session.decided = lambda: {k: getattr(session, k) for k in ("goal", "confirmed", "confirmed_goal")}  # (PickSession.decided)
    log = EpisodeLog()
    writer = VideoWriter(path, fake_trial(), log=log, mode="proactive", th_target=0.6, every_ticks=4)
    heat = np.random.default_rng(1).random((120, 160)).astype(np.float32)
    try:
        for tick in range(12):
            if tick == 2:  # an estimate arrives, then the robot commits to cup 1
                log.t_s.append(float(scene.t_s))
                log.probs.append([0.2, 0.8])
                log.frames.append(1)
            if tick == 5:
                session.phase, session.goal = "reach", (1, "wrap")
            if tick == 9:
                session.confirmed, session.confirmed_goal = True, (0, "handle")
                session.goal = (0, "handle")
            scene.step(1)
            writer(scene, session, heat if tick >= 2 else None)
    finally:
        writer.close()
    assert [text.split(" ")[0] for _, text in writer.events] == ["commit", "confirmation"]
    assert writer.events[1][1].endswith("re-target")

    video = cv2.VideoCapture(str(path))
    assert video.isOpened()
    frames = []
    while True:
        ok, frame = video.read()
        if not ok:
            break
        frames.append(frame)
    video.release()
    assert len(frames) == 3
    h, w = frames[0].shape[:2]
    assert h >= 480 and w >= 640 + 320
    assert frames[-1].std() > 10  # a rendered picture, not a blank frame


def test_look_at_projects_the_target_to_the_image_centre():
    from sim.camera import PinholeCamera

    cam = PinholeCamera(640, 480, 55.0)
    world_T_camera = look_at((0.45, -1.4, 1.65), (0.45, 0.0, 0.72))
    u, v = project_px(cam.intrinsics, world_T_camera, (0.45, 0.0, 0.72))
    assert abs(u - 319.5) <= 1 and abs(v - 239.5) <= 1
    assert project_px(cam.intrinsics, world_T_camera, (0.45, -3.0, 1.65)) is None  # behind the camera


def test_the_episode_plot_shows_the_threshold_and_each_cups_curve(tmp_path):
    """--plot, read back as pixels: the threshold's grey line and each cup's curve at their heights."""
    from scenarios.media import plot_episode
    from tests.helpers import GREY, MPL_BLUE, MPL_ORANGE, line_rows, read_rgb, value_row

    t = list(np.arange(40) / 30.0)
    log = EpisodeLog(t_s=t, probs=[[0.85, 0.15]] * 40, frames=list(range(1, 41)),
                     phases=[(0.0, "idle"), (0.5, "reach")])
    ep = {"mode": "proactive", "trial": 0, "th_target": 0.4, "commit_s": None, "confirmation_arrived_s": None,
          "completion_s": None, "target_perceived": 0}
    path = tmp_path / "episode.png"
    plot_episode(log, ep, path)
    img = read_rgb(path)
    for color, value in ((GREY, 0.4), (MPL_BLUE, 0.85), (MPL_ORANGE, 0.15)):
        rows = line_rows(img, color)
        assert rows, f"no line of {color} across the axes"
        assert abs(np.mean(rows) - value_row(img, value, 0.0, 1.02)) <= 3, (color, value, rows)
