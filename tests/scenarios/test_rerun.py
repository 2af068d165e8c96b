"""--rerun FILE.rrd (scenarios.pickup and scenarios.live) read back through rerun-sdk's own loader."""

from pathlib import Path

import pytest

from scenarios.config import PickupConfig
from scenarios.pickup import load_trials

pytest.importorskip("rerun", reason="pip install -e '.[viz]'")

# per episode: the 3-D robot and cups, the robot camera, the hand frames, the probabilities, the events
ENTITIES = ("world/robot/links", "world/robot/meshes/arm_2_link", "world/cups", "robot_camera", "hand/depth", "hand/rgb",
            "probability/cup_0", "probability/th_target", "events")


def read_back(path: Path) -> tuple[set[str], dict[str, set[str]]]:
    """(entity paths, timelines per entity path) of the recording in ``path``."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1, "one recording per run"
    store = reader.store()
    paths = {str(p).lstrip("/") for p in store.schema().entity_paths()}
    timelines: dict[str, set[str]] = {}
    for line in store.summary().splitlines():  # "/path rows=N static=B timelines=[...] cols=[...]"
        entity = line.split()[0].lstrip("/")
        names = line.split("timelines=[", 1)[1].split("]", 1)[0]
        timelines.setdefault(entity, set()).update(n.strip(" '") for n in names.split(",") if n.strip())
    return paths, timelines


def check_episode(paths: set[str], timelines: dict[str, set[str]], name: str, estimates: bool = True) -> None:
    wanted = ENTITIES if estimates else tuple(e for e in ENTITIES if not e.startswith("probability"))
    missing = [e for e in wanted if f"{name}/{e}" not in paths]
    assert not missing, f"{name}: no {missing} in {sorted(paths)[:20]}"
    for e in wanted:
        assert timelines[f"{name}/{e}"] == {name}, (e, timelines[f"{name}/{e}"])  # one timeline per episode


def probabilities_read_back(path: Path, name: str, k: int) -> tuple[list[float], list[float]]:
    """(times, values) of cup k's probability, read as the README shows (rerun.chunk, no DataFusion)."""
    from rerun.chunk import RrdReader

    t_s, values = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == f"/{name}/probability/cup_{k}":
            batch = chunk.to_record_batch()
            t_s += [ns / 1e9 for ns in batch.column(name).cast("int64").to_pylist()]  # (durations in ns)
            values += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
    return t_s, values


def test_the_robot_is_logged_as_its_urdf_visual_meshes_and_the_path_printed(tmp_path, capsys):
    """A few ticks on a real scene: each link's visual meshes (named by the URDF's <visual> mesh files,
    not the collision ones) under its moving transform; the estimates read back; the path printed."""
    import xml.etree.ElementTree as ET
    from types import SimpleNamespace

    import numpy as np

    from scenarios.rerun_log import RerunLog
    from sim.assets import resolve_package_uri, tiago_urdf_path
    from sim.scene import SceneConfig, TableScene

    rrd = tmp_path / "few.rrd"
    run = RerunLog(rrd)
    trial = {"t_s": [0.0], "hand_depth_mm": [np.zeros((60, 80), np.uint16)], "hand_rgb": [np.zeros((60, 80, 3), np.uint8)]}
    with TableScene(SceneConfig(n_cups=2)) as scene:
        scene.reset(0)
        ep = run.episode(trial, 0, "proactive", 0.6)
        session = SimpleNamespace(phase="reach", goal=None, confirmed=False, confirmed_goal=None, estimates=[],
                                  message="")
        session.decided = lambda: {k: getattr(session, k) for k in ("goal", "confirmed", "confirmed_goal")}  # (PickSession.decided)
        for tick in range(10):
            if tick in (2, 6):
                ep.estimate(tick / 240, [0.3 + tick / 20, 0.7 - tick / 20])
            scene.step(1)
            ep(scene, session)
    run.close()
    assert capsys.readouterr().out.strip().splitlines() == [f"wrote Rerun recording {rrd} (open it: rerun {rrd})"]
    paths, timelines = read_back(rrd)
    logged = {tuple(q.split("/")[-2:]) for q in paths if q.startswith("trial_000_proactive/world/robot/meshes/")
              and q.count("/") == 5}
    root = ET.parse(tiago_urdf_path()).getroot()
    visual = {(link.get("name"), Path(str(resolve_package_uri(m.get("filename")))).stem)
              for link in root.findall("link") for m in link.findall("visual/geometry/mesh")
              if link.get("name") != "hand_safety_box" and m.get("filename").endswith(".stl")}
    assert visual <= logged, sorted(visual - logged)[:5]
    assert not any(stem.endswith("_collision") and (link, stem) not in visual for link, stem in logged)
    assert timelines["trial_000_proactive/world/robot/meshes/arm_2_link"] == {"trial_000_proactive"}
    t_s, values = probabilities_read_back(rrd, "trial_000_proactive", 0)
    assert t_s == pytest.approx([2 / 240, 6 / 240], abs=1e-9) and values == pytest.approx([0.4, 0.6])


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from sim.recording import save_trial

    path = tmp_path_factory.mktemp("rerun") / "trial_00000.npz"
    save_trial(path, load_trials(PickupConfig.of(trials=1, seed=0))[0])
    return path


@pytest.mark.slow
def test_pickup_rerun_has_every_episode(recording, tmp_path, capsys):
    from scenarios import pickup

    rrd = tmp_path / "pickup.rrd"
    result = pickup.run(pickup.parse_args(["--proactive", "--recordings", str(recording), "--trials", "1",
                                           "--rerun", str(rrd)]))
    assert [e["mode"] for e in result["episodes"]] == ["proactive", "reactive"]
    assert f"wrote Rerun recording {rrd} (open it: rerun {rrd})" in capsys.readouterr().out.splitlines()
    paths, timelines = read_back(rrd)
    check_episode(paths, timelines, "trial_000_proactive")
    check_episode(paths, timelines, "trial_000_reactive", estimates=False)  # (reactive reads no estimate)
    assert not list(tmp_path.glob(".*partial"))


@pytest.mark.slow
def test_live_rerun_reads_back(recording, tmp_path, capsys):
    from scenarios import live

    rrd = tmp_path / "live.rrd"
    cfg, opts = live.parse_args(["--source", str(recording), "--no-server", "--rerun", str(rrd)])
    live.run(cfg, opts)
    assert f"wrote Rerun recording {rrd} (open it: rerun {rrd})" in capsys.readouterr().out.splitlines()
    paths, timelines = read_back(rrd)
    check_episode(paths, timelines, "trial_000_proactive")
    assert not any(p.startswith("trial_000_reactive") for p in paths)
