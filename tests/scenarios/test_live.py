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
