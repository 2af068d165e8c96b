"""The live page in a real browser: Debian's headless Chromium (through its chromedriver, selenium's
API; nothing downloaded) against ``scenarios.live`` fed by a recording.

Needs /usr/bin/chromium and /usr/bin/chromedriver (``.ci/run`` installs them with apt-get) and the
extras ``[live]`` and ``[browser-test]``. The screenshot is kept as the test's artefact in
``$TEST_ARTIFACTS`` (default ``out/test-artifacts/``, ignored by git).
"""

import os
import shutil
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("TEST_ARTIFACTS", REPO / "out" / "test-artifacts"))
CHROMIUM, CHROMEDRIVER = shutil.which("chromium") or "/usr/bin/chromium", shutil.which("chromedriver") or "/usr/bin/chromedriver"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--window-size=1400,900")


def browser(user_data_dir: Path):
    webdriver = pytest.importorskip("selenium.webdriver", reason="pip install -e '.[browser-test]'")
    from selenium.webdriver.chrome.service import Service

    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip("needs Debian's chromium and chromium-driver (.ci/run installs them)")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*FLAGS, f"--user-data-dir={user_data_dir}"):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)


@pytest.mark.slow

def _serve(cfg, opts):
    """``live.run`` on a thread; returns once its page serves: (``{"url": ...}``, the thread, its
    result: ``"run"`` when it ended, ``"error"`` if it raised)."""
    from scenarios import live  # (the live extra: the caller has checked it is installed)

    url: dict = {}
    ready = threading.Event()
    result: dict = {}

    def serve():
        try:
            result["run"] = live.run(cfg, opts, ready=lambda u: (url.setdefault("url", u), ready.set()))
        except BaseException as exc:  # (reported below, in the test's thread)
            result["error"] = exc
            ready.set()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert ready.wait(300), "the live server did not come up"
    assert "error" not in result, result.get("error")
    return url, thread, result


def test_page_shows_the_reach_and_the_completion(tmp_path):
    pytest.importorskip("fastapi", reason="pip install -e '.[live]'")
    pytest.importorskip("uvicorn", reason="pip install -e '.[live]'")
    from scenarios import live
    from sim.recording import save_trial
    from sim.trial_maker import RecordConfig, TrialMaker

    recording = tmp_path / "trial_00002.npz"  # trial 2 of python -m sim.record --seed 0: commits and re-targets
    maker = TrialMaker(RecordConfig(out=tmp_path, seed=0, trials=3))
    try:
        save_trial(recording, maker.make(0, 2))
    finally:
        maker.close()
    cfg, opts = live.parse_args(["--source", str(recording), "--port", "0", "--wait-page", "--linger-s", "20",
                                 "--view-fps", "3", "--estimator", "ien"])  # (the IEN's estimate moves frame by frame)
    url, thread, result = _serve(cfg, opts)
    driver = browser(tmp_path / "chromium-profile")
    try:
        driver.get(url["url"])
        # the page says it is ready once every view has a frame: a screenshot then shows the images
        ready_by = time.time() + 120
        while time.time() < ready_by and not driver.execute_script("return document.body.dataset.ready"):
            time.sleep(0.05)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(ARTIFACTS / "live_page_ready.png"))
        at_ready = driver.execute_script("return ['hmd', 'third', 'hand'].map(id => { const i = document.getElementById(id); "
                                         "return [i.src.slice(0, 15), i.naturalWidth, i.getBoundingClientRect().width]; })")
        assert all(src.startswith("data:image/jpeg") for src, _, _ in at_ready), at_ready
        assert all(w >= 180 for _, w, _ in at_ready), at_ready
        assert sum(shown for _, _, shown in at_ready) > 0.8 * 1400, at_ready  # the views use the window's width
        seen, completion, deadline = set(), None, time.time() + 240
        while time.time() < deadline and completion is None:
            values = driver.execute_script(
                "return Array.from(document.querySelectorAll('[id^=p-]')).map(e => e.textContent)")
            if values and "-" not in values:
                seen.add(tuple(values))
            cells = driver.execute_script("return Array.from(document.querySelectorAll('td.completion')).map(e => e.textContent)")
            if cells:
                completion = cells[0]
            time.sleep(0.1)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shot = ARTIFACTS / "live_page.png"
        driver.save_screenshot(str(shot))
        images = driver.execute_script("return ['hmd', 'third', 'hand'].map(id => document.getElementById(id).naturalWidth)")
        events = driver.execute_script("return document.getElementById('events').textContent")
    finally:
        driver.quit()
    thread.join(60)
    assert "error" not in result, result.get("error")
    (ep,) = result["run"]["episodes"]
    assert len(seen) >= 5, f"the probabilities on the page changed only {len(seen)} times during the reach"
    assert completion == f"{ep['completion_s']:.2f} s", (completion, ep["completion_s"])
    assert all(w > 0 for w in images), images  # the stereo pair, the robot and the hand were shown
    assert "commit" in events and "confirmation" in events, events
    assert shot.stat().st_size > 10_000


def test_server_serves_the_page_state_and_buttons():
    """The FastAPI app under uvicorn (no episode): the page, the state, the buttons' commands, and a
    second server on the same port refused in one line."""
    import json
    import urllib.request

    pytest.importorskip("fastapi", reason="pip install -e '.[live]'")
    from scenarios.config import PickupError
    from scenarios.live_server import LiveHub, LiveServer, bind

    hub = LiveHub()
    hub.publish({"status": "running", "probs": [0.2, 0.7]})
    server = LiveServer(hub, bind("127.0.0.1", 0))
    try:
        page = urllib.request.urlopen(server.url + "/", timeout=10).read().decode()
        assert "confirm cup" in page and "/ws" in page
        assert '"probs": [0.2, 0.7]' in page  # (the latest state, in the page itself)
        assert json.loads(urllib.request.urlopen(server.url + "/api/state", timeout=10).read())["probs"] == [0.2, 0.7]
        for path in ("/api/confirm/1", "/api/next"):
            urllib.request.urlopen(urllib.request.Request(server.url + path, method="POST"), timeout=10).read()
        assert [hub.command(), hub.command(), hub.command()] == [("confirm", 1), ("next",), None]
        with pytest.raises(PickupError, match="in use"):
            bind("127.0.0.1", int(server.url.rsplit(":", 1)[1]))
        # the trials table stays filled while the next trial publishes its states
        hub.update(status="trial done", completed=[{"trial": 0, "completion_s": 4.2}])
        hub.publish({"status": "running", "trial": 1})
        assert json.loads(urllib.request.urlopen(server.url + "/api/state", timeout=10).read())["completed"] == [
            {"trial": 0, "completion_s": 4.2}]
        # a trial about to start: the page's request waits for its first frames, watched meanwhile, and has them
        hub.update(status="preparing")
        watched = []

        def frames():
            while not hub.watching():
                time.sleep(0.01)
            watched.append(True)
            time.sleep(0.3)
            hub.publish_jpegs({v: b"\xff\xd8jpeg" for v in ("hmd", "third", "hand")})

        threading.Thread(target=frames, daemon=True).start()
        page = urllib.request.urlopen(server.url + "/", timeout=10).read().decode()
        assert watched and '"hmd": "/9hqcGVn"' in page, page[-300:]
    finally:
        server.stop()


def _gaze_csv(path: Path, points, t0: float = -1.0, t1: float = 2.0, rate_hz: float = 100.0) -> Path:
    """A plain gaze CSV (HMD pixels): ``points`` [(from_s, (x, y))], each held until the next."""
    import numpy as np

    rows = ["t_s,x_px,y_px,confidence"]
    for t in np.arange(t0, t1, 1.0 / rate_hz):
        x, y = [p for start, p in points if start <= t + 1e-9][-1]
        rows.append(f"{t:.4f},{x:.3f},{y:.3f},0.95")
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.slow
def test_page_draws_the_gaze_point_on_the_hmd_view(tmp_path):
    """--gaze FILE.csv: the page draws the latest gaze point on both eyes of the HMD pair, where the
    file's HMD pixel is (u = (x + 0.5) / W of one eye's width, v likewise), and moves it when the
    stream moves: the ring's centre measured in the browser against the image's box."""
    pytest.importorskip("fastapi", reason="pip install -e '.[live]'")
    pytest.importorskip("uvicorn", reason="pip install -e '.[live]'")
    from scenarios import live
    from sim.recording import save_trial
    from sim.trial_maker import RecordConfig, TrialMaker

    recording = tmp_path / "trial_00002.npz"
    maker = TrialMaker(RecordConfig(out=tmp_path, seed=0, trials=3))
    try:
        save_trial(recording, maker.make(0, 2))
    finally:
        maker.close()
    # HMD 320 x 240 each eye: first a point left of centre, from 4.5 s (the reactive episode lasts 5.25 s,
    # the page's first frames come within a few seconds of t = 0) one at the lower right
    first, second = (74.5, 70.5), (249.5, 199.5)
    csv = _gaze_csv(tmp_path / "gaze.csv", [(-1.0, first), (4.5, second)], t1=7.0)
    cfg, opts = live.parse_args(["--source", str(recording), "--port", "0", "--wait-page", "--linger-s", "3",
                                 "--view-fps", "2", "--mode", "reactive", "--gaze", str(csv)])
    url, thread, result = _serve(cfg, opts)
    driver = browser(tmp_path / "chromium-profile")
    measure = ("const img = document.getElementById('hmd').getBoundingClientRect();"
               "return ['left', 'right'].map(e => { const m = document.getElementById('gaze-' + e);"
               "const r = m.getBoundingClientRect(); return [getComputedStyle(m).display, r.left + r.width / 2,"
               "r.top + r.height / 2, img.left, img.top, img.width, img.height]; })"
               ".concat([document.getElementById('gazeinfo').textContent]);")
    try:
        driver.get(url["url"])
        seen, deadline = [], time.time() + 120
        while time.time() < deadline:
            *eyes, info = driver.execute_script(measure)
            if all(d == "block" for d, *_ in eyes):
                seen.append((eyes, info))
                if float(info.rsplit(" at ", 1)[1].split()[0]) >= 4.6:
                    break
            time.sleep(0.05)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(ARTIFACTS / "live_page_gaze.png"))
    finally:
        driver.quit()
    thread.join(60)
    assert "error" not in result, result.get("error")
    assert seen, "the page never drew the gaze point"

    def expected(point, eye, box):
        left, top, width, height = box
        return left + (eye * 0.5 + 0.5 * (point[0] + 0.5) / 320) * width, top + (point[1] + 0.5) / 240 * height

    drawn = []
    for eyes, info in seen:
        # (the robot pixel the page writes: the HMD pixel at half scale, the robot image 160 x 120)
        point = first if "(37.0, 35.0) robot px" in info else second if "(124.5, 99.5) robot px" in info else None
        assert point is not None, info
        for eye, (_, x, y, *box) in enumerate(eyes):
            ex, ey = expected(point, eye, box)
            assert abs(x - ex) <= 1.0 and abs(y - ey) <= 1.0, (eye, x, y, ex, ey, info)
        drawn.append(point)
    # the latest point: the ring moved with the stream
    assert drawn[0] == first and drawn[-1] == second, [info for _, info in seen]
    (ep,) = result["run"]["episodes"]
    assert ep["live"]["gaze"]["samples_released"] > 0
