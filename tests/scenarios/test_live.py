"""scenarios.live: sources, the paced loop's equivalence with scenarios.pickup, --save, bad input."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scenarios.config import PickupError
from scenarios.live_episode import LagMeter
from scenarios.live_sources import RecordingFeed, hand_geometry_index, parse_source, to_hand_geometry
from sim.hand_camera import resize_depth_mm

REPO = Path(__file__).resolve().parents[2]
# the decisions and the outcome: the same simulated timeline, whatever the pacing
SAME = ("commit_s", "commit_frame", "wrong_commits", "retargets", "success", "completion_s", "reason", "grasp_used",
        "confirmation_sent_s", "confirmation_arrived_s", "target", "target_perceived", "grasp_type")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Trial 2 of ``python -m sim.record --seed 0`` (a reach the shipped IEN first gets wrong:
    commits and re-targets), saved once."""
    return recorded_trial(tmp_path_factory.mktemp("live") / "rec" / "trial_00002.npz", 0, 2)


def recorded_trial(path: Path, seed: int, index: int) -> Path:
    from sim.recording import save_trial
    from sim.trial_maker import RecordConfig, TrialMaker

    maker = TrialMaker(RecordConfig(out=path.parent, seed=seed, trials=index + 1))
    try:
        save_trial(path, maker.make(seed, index))
    finally:
        maker.close()
    return path


def run_cli(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "scenarios.live", *args], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=timeout)


def error_lines(proc) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.strip() and "pybullet build time" not in line]


def assert_one_line(proc, *needles):
    lines = error_lines(proc)  # (pybullet's import banner aside)
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("python -m scenarios.live: error:"), lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# ----------------------------------------------------------------------------- sources, fast
def test_nominal_d435_geometry_is_the_documented_downscale():
    """For the nominal intrinsics (fx = fy = 384 px at 640 x 480) the sampling is sim.hand_camera's own
    nearest-neighbour downscale to 80 x 60 (fx = fy = 48 px), bit for bit."""
    rng = np.random.default_rng(0)
    depth = rng.integers(0, 4000, (480, 640)).astype(np.uint16)
    index = hand_geometry_index(640, 480, 384.0, 384.0, 319.5, 239.5)
    np.testing.assert_array_equal(to_hand_geometry(depth, index), resize_depth_mm(depth, 80, 60))


def test_other_intrinsics_keep_the_recordings_focal_length():
    """A device with a longer focal length is sampled more densely around its own principal point,
    so a ray keeps its pixel of the 80 x 60 (fx = 48) image; outside the device's view: no return."""
    rows, cols, valid = hand_geometry_index(640, 480, 420.0, 420.0, 322.0, 241.0)
    # OpenCV's nearest convention (a cell's first sample): output column 40 starts at the principal point
    assert cols[40] == 322 and rows[30] == 241
    assert abs((cols[50] - cols[30]) - 20 * 420.0 / 48.0) <= 1.0
    assert not valid[30, 0] and not valid[0, 40] and valid[30, 40]  # a narrower view than the recordings': its edges have no return
    wide = hand_geometry_index(320, 240, 384.0, 384.0, 159.5, 119.5)[2]
    assert not wide.all() and wide[30, 40]  # a narrower sensor leaves the edges invalid
    depth = np.full((240, 320), 700, np.uint16)
    out = to_hand_geometry(depth, hand_geometry_index(320, 240, 384.0, 384.0, 159.5, 119.5))
    assert out[0, 0] == 0 and out[30, 40] == 700


def test_recording_feed_releases_at_the_time_stamps_in_sending_order(recording):
    from scenarios.episode import reach_end_s
    from sim.recording import load_trial

    trial = load_trial(recording)
    feed = RecordingFeed(trial)
    first = feed.poll(0.05)
    assert [m for _, m in first] == [("frame", 0), ("frame", 1)]  # 30 fps: t = 0 and 1/30
    rest = feed.poll(1e9)
    confirm = [t for t, m in rest if m == ("confirm",)]
    assert confirm == [reach_end_s(trial)]
    times = [t for t, _ in first + rest]
    assert times == sorted(times) and len(times) == len(trial["t_s"]) + 1
    assert feed.poll(1e9) == []


def test_lag_meter_reports_behind():
    meter = LagMeter(30.0)
    for k in range(10):
        meter.tick(k / 30, 0.01)
        meter.frame(0.01, 0.16)
    meter.tick(0.4, 0.2)  # 6 frames behind
    meter.frame(0.2, 0.35)
    rep = meter.report()
    assert rep["lag_frames"]["median"] == pytest.approx(0.3)
    assert rep["lag_frames"]["max"] == pytest.approx(6.0)
    assert rep["frames_behind"] == 1 and rep["fell_behind_at"] == [(0.4, 6.0)]
    assert not rep["kept_pace"]


@pytest.mark.parametrize("spec,needle", [
    ("kinect", "unknown source"),
    ("missing.npz", "no such recording"),
    ("webcam:x", "camera number"),
])
def test_bad_source_spec(spec, needle):
    with pytest.raises(PickupError, match=needle):
        parse_source(spec)


def test_a_malformed_recording_names_the_file(tmp_path):
    bad = tmp_path / "trial_00000.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(PickupError, match="trial_00000.npz.*not a readable .npz"):
        parse_source(str(tmp_path))


# ----------------------------------------------------------------------------- bad input: the CLI, one line each
def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, recording):
    out = tmp_path / "out.json"
    assert_one_line(run_cli("--source", "kinect", "--json", str(out)), "--source kinect", "unknown source")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 broken")
    assert_one_line(run_cli("--source", str(bad), "--json", str(out)), "bad.npz")
    assert_one_line(run_cli("--source", "webcam:7", "--json", str(out)), "webcam:7", "does not open")
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        assert_one_line(run_cli("--source", "realsense", "--json", str(out)), "pyrealsense2", ".[live]")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        assert_one_line(run_cli("--source", str(recording), "--port", str(port), "--json", str(out)),
                        f"--port {port}", "in use")
    assert_one_line(run_cli("--source", str(recording), "--gaze-lead-s", "0.5", "--json", str(out)),
                    "--gaze-lead-s", "--gaze FILE")  # (a source's gaze is its own)
    assert not out.exists() and not list(tmp_path.glob(".*partial"))


def test_cli_rerun_without_the_extra(tmp_path, recording):
    """--rerun where rerun-sdk cannot be imported: one line naming the extra; no .rrd."""
    shadow = tmp_path / "shadow" / "rerun"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('rerun-sdk is not installed here')\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(shadow.parent), str(REPO)])}
    rrd = tmp_path / "run.rrd"
    for module in ("scenarios.live", "scenarios.pickup"):
        args = ["--source", str(recording), "--no-server"] if module == "scenarios.live" else \
            ["--recordings", str(recording), "--trials", "1"]
        proc = subprocess.run([sys.executable, "-m", module, *args, "--rerun", str(rrd)], capture_output=True,
                              text=True, cwd=REPO, env=env, timeout=300)
        lines = error_lines(proc)
        assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert "rerun-sdk" in lines[0] and ".[viz]" in lines[0], lines[0]
    assert not rrd.exists() and not list(tmp_path.glob(".*partial"))


# ----------------------------------------------------------------------------- the same timeline as scenarios.pickup
@pytest.fixture(scope="module")
def played(recording, tmp_path_factory):
    """The recording through scenarios.pickup --recordings, and as the live source (paced by the
    wall clock, --save), both proactive at 250 ms latency."""
    from scenarios import live, pickup

    out = tmp_path_factory.mktemp("played")
    # (the live console charges planning its wall time by default: the charged clock gives pickup's timeline)
    settings = ["--latency-ms", "250", "--jitter-ms", "20", "--seed", "1", "--plan-clock", "charged",
                "--estimator", "ien"]  # (the IEN: this trial's re-target is meant)
    replay = pickup.run(pickup.parse_args(["--proactive", "--no-baseline", "--recordings", str(recording),
                                           "--trials", "1", *settings, "--json", str(out / "pickup.json")]))
    cfg, opts = live.parse_args(["--source", str(recording), "--no-server", "--save", str(out / "saved"), *settings,
                                 "--json", str(out / "live.json")])
    return replay, live.run(cfg, opts), out


@pytest.mark.slow
def test_live_recording_gives_pickups_episode(played):
    replay, result, out = played
    (a,), (b,) = replay["episodes"], result["episodes"]
    assert a["retargets"] >= 1, "this trial is meant to re-target"
    for key in SAME:
        assert a.get(key) == b.get(key), (key, a.get(key), b.get(key))
    assert b["success"]
    # the live figures: every frame the estimator read was measured
    assert b["live"]["frames"] == min(60, b["live"]["frames"]) and b["live"]["frames"] > 30
    assert b["live"]["frame_to_command_ms"]["median"] >= 250 - 20  # the channel's latency is real time now
    written = json.loads((out / "live.json").read_text())  # scenarios.pickup's --json, with the live figures
    assert {"config", "modes", "episodes"} <= set(written) and set(written["modes"]) == {"proactive"}
    assert written["episodes"][0]["completion_s"] == b["completion_s"] and "lag_frames" in written["episodes"][0]["live"]


@pytest.mark.slow
def test_saved_live_trial_is_the_trial_shown(played, recording):
    from sim.recording import load_trial

    _, _, out = played
    saved, source = load_trial(out / "saved" / "trial_00000.npz"), load_trial(recording)
    assert set(saved) == set(source)
    for key, value in source.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(saved[key], value, err_msg=key)
        else:
            assert saved[key] == value, key


# ----------------------------------------------------------------------------- a camera's session
class PlayedCamera:
    """A camera device that shows a recording's hand frames at 30 fps (the live code around it is
    the real one: the reading thread, the stamps, the page's confirmation, --save)."""

    name = "played-camera"
    modalities = ("depth", "rgb")

    def __init__(self, trial: dict):
        self.trial, self.k, self.next_at = trial, 0, None

    def read(self):
        import time

        now = time.perf_counter()
        self.next_at = now if self.next_at is None else self.next_at
        time.sleep(max(self.next_at - now, 0.0))
        self.next_at += 1 / 30
        k = min(self.k, len(self.trial["t_s"]) - 1)
        self.k += 1
        return self.trial["hand_depth_mm"][k], self.trial["hand_rgb"][k]

    def close(self):
        pass


@pytest.mark.slow
def test_a_camera_session_saved_replays_in_pickup(recording, tmp_path):
    """A camera's trial: started by "next trial", confirmed on the page ("confirm cup k"), saved by
    --save as a recording; scenarios.pickup --recordings replays it with the same decisions."""
    import threading
    import time

    from scenarios import live, pickup
    from scenarios.live_server import LiveHub
    from scenarios.live_sources import CameraSource
    from sim.recording import load_trial

    hub = LiveHub()
    hub.commands.put(("next",))
    cfg, opts = live.parse_args(["--source", "webcam", "--no-server", "--trials", "1", "--seed", "7",
                                 "--plan-clock", "charged", "--save", str(tmp_path / "session"), "--json", str(tmp_path / "live.json")])

    def confirm_when_running():
        while hub.snapshot()[1].get("status") != "running":
            time.sleep(0.05)
        time.sleep(1.6)  # the user watches the robot for a while, then confirms the cup it heads for (or cup 0)
        st = hub.snapshot()[1]
        probs = st.get("probs") or [1.0]
        hub.commands.put(("confirm", int(np.argmax(probs))))

    threading.Thread(target=confirm_when_running, daemon=True).start()
    result = live.run(cfg, opts, hub=hub, source=CameraSource(PlayedCamera(load_trial(recording)), 7))
    (ep,) = result["episodes"]
    # (whether the robot then lifts the cup is the controller's business: the confirmation's moment is the wall clock's)
    assert ep.get("confirmation_arrived_s") is not None, ep["reason"]
    saved = load_trial(tmp_path / "session" / "trial_00000.npz")
    assert saved["source"] == "import" and saved["target_index"] == ep["target"]
    assert saved["t_s"][-1] == pytest.approx(ep["confirmation_sent_s"])
    replay = pickup.run(pickup.parse_args(["--proactive", "--no-baseline", "--recordings", str(tmp_path / "session"),
                                           "--trials", "1", "--seed", "7"]))
    (again,) = replay["episodes"]
    for key in SAME:
        assert again.get(key) == ep.get(key), (key, again.get(key), ep.get(key))


# ----------------------------------------------------------------------------- --gaze FILE.csv: the eye tracker's stream
def hmd_point_of_cup(trial: dict, cup: int) -> tuple[float, float]:
    """The HMD pixel (column, row) over cup ``cup``'s box centre in the recording's robot image
    (the inverse of sim.gaze.hmd_to_robot_px: scale only)."""
    from scenarios.episode import scene_config_from_trial

    sc = scene_config_from_trial(trial)
    h, w = trial["robot_rgb"].shape[:2]
    x0, y0, x1, y1 = trial["cup_bboxes_px"][cup]
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return (cx + 0.5) * sc.hmd_width / w - 0.5, (cy + 0.5) * sc.hmd_height / h - 0.5


def write_gaze_csv(path: Path, points, t0: float = -1.0, t1: float = 2.0, rate_hz: float = 100.0,
                   shift_s: float = 0.0) -> Path:
    """A plain gaze CSV (t_s,x_px,y_px,confidence) at ``rate_hz``: ``points`` [(from_s, (x, y))] in HMD
    pixels, each held until the next; every 25th sample lost (blank point, confidence 0); times + shift_s."""
    rows = ["t_s,x_px,y_px,confidence"]
    for k, t in enumerate(np.arange(t0, t1, 1.0 / rate_hz)):
        x, y = [p for start, p in points if start <= t + 1e-9][-1] if t >= points[0][0] else points[0][1]
        rows.append(f"{t + shift_s:.4f},,,0" if k % 25 == 7 else f"{t + shift_s:.4f},{x:.3f},{y:.3f},0.95")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_gaze_samples_arrive_by_their_time_stamps(recording):
    """run_paced on a fake clock: each sample of the stream is released at the first poll at or
    after its own time stamp (never before), beside the frames; each hand frame's estimator step
    gets the samples released after the previous frame's stamp and by its own -- for a recording,
    exactly intent.gaze.gaze_for_frame's (the timeline of scenarios.pickup)."""
    from types import SimpleNamespace

    from intent.gaze import gaze_for_frame
    from scenarios.live_episode import LiveEpisode, run_paced
    from scenarios.live_gaze import GazeArrivals, GazeFeed
    from sim.recording import load_trial

    trial = load_trial(recording)
    track = trial["gaze"]
    assert track is not None and track.t_s[0] < 0 < track.t_s[-1]

    class Estimator:
        reads_gaze = True

        def __init__(self):
            self.got = []

        def submit(self, frame, **kw):
            self.got.append(kw["gaze"])

    class Episode(LiveEpisode):  # (LiveEpisode's send and gaze delivery; a stand-in clock and physics)
        def __init__(self):
            self.trial, self.modality, self.estimator = trial, "depth", Estimator()
            self.cfg = SimpleNamespace(estimator=SimpleNamespace(ien_frames=60))
            self.channel = SimpleNamespace(send=lambda t, m: None)
            self.scene, self.frames_read, self.sent_frames, self.release_s = SimpleNamespace(t_s=0.0), 0, 0, {}
            self.confirm_sent, self.ep, self.gaze = False, {}, GazeArrivals((160, 120), track.style)
            self.confirmed_cup, self.confirmed_grasp = 0, "wrap"
            self.sends = []

        def send(self, t_sent, message):
            self.sends.append((clock.now, message[0]))
            super().send(t_sent, message)

        def tick(self):
            self.scene.t_s += 1 / 240
            return self.scene.t_s > 2.1

    class FakeClock:  # (a quarter of a tick per call: the loop runs a little behind, never sleeps long)
        now = 0.0

        def __call__(self):
            self.now += 1 / 960
            return self.now

    clock = FakeClock()
    polls = []

    class Spy(GazeFeed):
        def poll(self, now_s):
            out = super().poll(now_s)
            polls.append((now_s, [m[1] for _, m in out if m[0] == "gaze"]))
            return out

    episode = Episode()
    t0 = run_paced(episode, Spy(RecordingFeed(trial), track), LagMeter(30.0), clock=clock)
    released = [(now, chunk) for now, chunks in polls for chunk in chunks]
    t_all = np.concatenate([c.t_s for _, c in released])
    np.testing.assert_array_equal(t_all, track.t_s[track.t_s <= polls[-1][0]])  # each sample once, in order
    previous = -np.inf
    for now, chunk in released:
        assert chunk.t_s[-1] <= now, "a sample was released before its time stamp"
        earlier = [p for p, _ in polls if p < now]
        assert not earlier or chunk.t_s[0] > max(earlier), "a sample was held past the poll after its stamp"
        assert chunk.t_s[0] > previous
        previous = chunk.t_s[-1]
    kinds = [k for _, k in episode.sends]
    assert kinds[0] == "gaze" and "frame" in kinds  # (the samples before t = 0 come with the first poll, first)
    got = episode.estimator.got
    assert len(got) == len(trial["t_s"])
    for k, chunk in enumerate(got):
        want = gaze_for_frame(track, trial["t_s"], k)
        np.testing.assert_array_equal(chunk.t_s, want.t_s, err_msg=f"frame {k}")
        np.testing.assert_array_equal(chunk.px, want.px, err_msg=f"frame {k}")
        np.testing.assert_array_equal(chunk.valid, want.valid, err_msg=f"frame {k}")
    assert t0 > 0
    # the page's point: the latest valid sample released, as one HMD eye's normalised point
    last = int(np.flatnonzero(track.valid & (track.t_s <= polls[-1][0]))[-1])
    shown = episode.gaze.latest(polls[-1][0])
    x, y = track.px[last]
    assert shown["u"] == pytest.approx((x + 0.5) / 160, abs=1e-5) and shown["v"] == pytest.approx((y + 0.5) / 120, abs=1e-5)
    assert shown["t_s"] == pytest.approx(track.t_s[last], abs=1e-3)


def test_a_camera_trials_saved_gaze_is_what_had_arrived():
    from scenarios.live_sources import gaze_until
    from sim.recording import GazeTrack

    track = GazeTrack(np.array([-0.5, 0.1, 0.2, 0.9]), np.zeros((4, 2)), np.ones(4, bool), {"name": "import"})
    kept = gaze_until(track, 0.0, 0.5)
    np.testing.assert_array_equal(kept.t_s, [-0.5, 0.1, 0.2])
    assert gaze_until(track, 1.0, 0.5) is None  # (nothing from the frames' span: no gaze)


@pytest.mark.parametrize("problem", ["missing columns", "no overlap", "outside", "offset without gaze"])
def test_cli_bad_gaze_file_is_one_line_and_writes_nothing(problem, tmp_path, recording):
    """A gaze file with missing columns, no overlap in time with the hand stream, or points outside
    the image: one line naming the file and the problem, exit 2, nothing written."""
    from sim.recording import load_trial

    trial = load_trial(recording)
    csv = tmp_path / "gaze.csv"
    extra = []
    if problem == "missing columns":
        csv.write_text("t_s,x_px,confidence\n0.0,10,0.9\n0.1,11,0.9\n")
        needles = ["gaze.csv", "missing columns y_px"]
    elif problem == "no overlap":
        write_gaze_csv(csv, [(-1.0, hmd_point_of_cup(trial, 0))])
        extra = ["--gaze-offset-s", "100"]
        needles = ["gaze.csv", "no overlap in time with the hand frames", "--gaze-offset-s 100"]
    elif problem == "outside":
        write_gaze_csv(csv, [(-1.0, hmd_point_of_cup(trial, 0)), (0.5, (400.0, 100.0))])
        needles = ["gaze.csv", "outside the 320x240 HMD image", "(400, 100)"]
    else:
        extra, needles = ["--gaze-offset-s", "2"], ["--gaze-offset-s needs --gaze FILE.csv"]
    out = tmp_path / "out.json"
    args = ["--source", str(recording), "--no-server", "--estimator", "gaze", "--json", str(out), "--save",
            str(tmp_path / "saved"), *extra]
    if problem != "offset without gaze":
        args += ["--gaze", str(csv)]
    proc = run_cli(*args)
    assert_one_line(proc, *needles)
    assert "gaze:" not in proc.stdout  # (refused before the run began)
    assert not out.exists() and not (tmp_path / "saved").exists()


@pytest.mark.slow
def test_live_gaze_file_names_the_fixated_cup(tmp_path, recording):
    """A recording played live with --gaze (a CSV that looks at the cup the user does not reach for,
    its clock 50 s ahead, --gaze-offset-s -50) and --estimator gaze: the robot heads for the fixated
    cup, the file's samples (not the recording's own) reached the estimator, and --save keeps them."""
    from scenarios import live
    from sim.recording import load_trial

    trial = load_trial(recording)
    other = 1 - trial["target_index"] if len(trial["cup_bboxes_px"]) == 2 else (trial["target_index"] + 1) % 3
    csv = write_gaze_csv(tmp_path / "gaze.csv", [(-1.0, hmd_point_of_cup(trial, other))], shift_s=50.0)
    cfg, opts = live.parse_args(["--source", str(recording), "--no-server", "--estimator", "gaze", "--gaze", str(csv),
                                 "--gaze-offset-s", "-50", "--save", str(tmp_path / "saved"),
                                 "--json", str(tmp_path / "live.json")])
    result = live.run(cfg, opts)
    (ep,) = result["episodes"]
    commits = ep["live"]["commits"]
    assert commits and commits[0][2] == other, (commits, other)  # the first commit: the looked-at cup
    assert ep["wrong_commits"] >= 1 and ep["success"]  # (the confirmation then takes the robot to the user's cup)
    gaze = ep["live"]["gaze"]
    assert gaze["stream"] == str(csv) and gaze["samples_released"] == 300 and gaze["valid_released"] == 288
    assert gaze["to_estimator"] == int(np.sum(np.arange(-1.0, 2.0, 0.01) <= trial["t_s"][-1] + 1e-9))
    assert result["live"]["gaze"] == {"file": str(csv), "format": None, "offset_s": -50.0, "min_confidence": None}
    saved = load_trial(tmp_path / "saved" / "trial_00000.npz")["gaze"]
    assert saved.style["file"] == "gaze.csv" and saved.style["offset_s"] == -50.0
    assert len(saved.t_s) == 300 and saved.t_s[0] == pytest.approx(-1.0)


@pytest.mark.slow
def test_a_camera_session_with_gaze_saved_replays_in_pickup(recording, tmp_path):
    """A camera's trial with --gaze and --estimator gaze (the stream from the trial's t = 0, looking
    at cup 0 of the fresh scene): the page's confirmation goes to the looked-at cup, --save keeps the
    samples that had arrived by the last frame, and scenarios.pickup --recordings replays the saved
    trial with the same decisions (each frame had the samples up to its own stamp)."""
    import threading
    import time

    from scenarios import live, pickup
    from scenarios.live_server import LiveHub
    from scenarios.live_sources import CameraSource, scene_trial
    from sim.recording import load_trial

    scene = scene_trial(7, 0)  # (the camera session's first trial: scene seed --seed + 0)
    csv = write_gaze_csv(tmp_path / "gaze.csv", [(-1.0, hmd_point_of_cup(scene, 0))], t1=30.0)
    hub = LiveHub()
    hub.commands.put(("next",))
    cfg, opts = live.parse_args(["--source", "webcam", "--no-server", "--trials", "1", "--seed", "7", "--estimator",
                                 "gaze", "--gaze", str(csv), "--plan-clock", "charged",
                                 "--save", str(tmp_path / "session")])

    def confirm_when_running():
        while hub.snapshot()[1].get("status") != "running":
            time.sleep(0.05)
        time.sleep(1.6)
        st = hub.snapshot()[1]
        assert st["gaze"] is not None and st["gaze_stream"]
        hub.commands.put(("confirm", int(np.argmax(st.get("probs") or [1.0]))))

    threading.Thread(target=confirm_when_running, daemon=True).start()
    result = live.run(cfg, opts, hub=hub, source=CameraSource(PlayedCamera(load_trial(recording)), 7))
    (ep,) = result["episodes"]
    assert ep.get("confirmation_arrived_s") is not None, ep["reason"]
    assert ep["target"] == 0 and ep["live"]["commits"][0][2] == 0, (ep["target"], ep["live"]["commits"])
    saved = load_trial(tmp_path / "session" / "trial_00000.npz")
    assert saved["gaze"] is not None and saved["gaze"].t_s[-1] <= saved["t_s"][-1]
    assert ep["live"]["gaze"]["to_estimator"] <= len(saved["gaze"].t_s)
    replay = pickup.run(pickup.parse_args(["--proactive", "--no-baseline", "--recordings", str(tmp_path / "session"),
                                           "--trials", "1", "--seed", "7", "--estimator", "gaze"]))
    (again,) = replay["episodes"]
    for key in SAME:
        assert again.get(key) == ep.get(key), (key, again.get(key), ep.get(key))


def test_a_camera_gaze_stream_must_reach_the_trials_start(tmp_path):
    """A camera's frames start at 0 s and have no end yet: a stream that ends before 0 s (after the
    offset) is refused in one line naming the file; one that reaches past 0 s is taken."""
    from types import SimpleNamespace

    from scenarios.live_gaze import GazeOptions, gaze_tracks

    csv = write_gaze_csv(tmp_path / "gaze.csv", [(-1.0, (160.0, 120.0))], t0=-1.0, t1=0.5)
    camera = SimpleNamespace(kind="camera")
    with pytest.raises(PickupError, match=r"gaze\.csv: no overlap in time .* a camera's frames from 0 s on"):
        gaze_tracks(GazeOptions(csv, offset_s=-1.0), camera)
    track = gaze_tracks(GazeOptions(csv), camera)
    assert track.valid.sum() == 144 and track.px[track.valid][0] == pytest.approx([79.75, 59.75])  # (HMD 320x240 -> robot 160x120)
