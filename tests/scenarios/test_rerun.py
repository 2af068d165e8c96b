"""--rerun FILE.rrd (scenarios.pickup and scenarios.live) read back through rerun-sdk's own loader."""

from pathlib import Path

import pytest

from scenarios.config import PickupConfig
from scenarios.pickup import load_trials

pytest.importorskip("rerun", reason="pip install -e '.[viz]'")

# per episode: the 3-D robot and cups, the robot camera, the hand frames, the probabilities, the events
ENTITIES = ("world/robot/links", "world/robot/skeleton", "world/cups", "robot_camera", "hand/depth", "hand/rgb",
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


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from sim.recording import save_trial

    path = tmp_path_factory.mktemp("rerun") / "trial_00000.npz"
    save_trial(path, load_trials(PickupConfig.of(trials=1, seed=0))[0])
    return path


@pytest.mark.slow
def test_pickup_rerun_has_every_episode(recording, tmp_path):
    from scenarios import pickup

    rrd = tmp_path / "pickup.rrd"
    result = pickup.run(pickup.parse_args(["--proactive", "--recordings", str(recording), "--trials", "1",
                                           "--rerun", str(rrd)]))
    assert [e["mode"] for e in result["episodes"]] == ["proactive", "reactive"]
    paths, timelines = read_back(rrd)
    check_episode(paths, timelines, "trial_000_proactive")
    check_episode(paths, timelines, "trial_000_reactive", estimates=False)  # (reactive reads no estimate)
    assert not list(tmp_path.glob(".*partial"))


@pytest.mark.slow
def test_live_rerun_reads_back(recording, tmp_path):
    from scenarios import live

    rrd = tmp_path / "live.rrd"
    cfg, opts = live.parse_args(["--source", str(recording), "--no-server", "--rerun", str(rrd)])
    live.run(cfg, opts)
    paths, timelines = read_back(rrd)
    check_episode(paths, timelines, "trial_000_proactive")
    assert not any(p.startswith("trial_000_reactive") for p in paths)
