"""Real human reaches as kinematics CSVs (``sim.human_reach``) and their replay as a session
(``python -m sim.record --kinematics DIR``)."""

import json
from pathlib import Path

import numpy as np
import pytest

from sim import human_reach
from sim import record as record_cli
from sim.kinematics_csv import read_kinematics_csv
from sim.record import parse_args, record_dataset
from sim.recording import load_trial
from sim.trial_maker import RecordConfig, TrialMaker
from tests.helpers import refused  # one stderr line 'python -m PROG: error: ...', exit 2

UNMEASURABLE = [0, 8, 20, 22, 24]  # mocap trials whose movement end falls in a gap (docs/user-model.md)


@pytest.fixture(scope="module")
def csv_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("human_csv")
    assert human_reach.main(["--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def session(csv_dir, tmp_path_factory):
    """Two exported reaches replayed as trials 0 and 1 of seed 3 by one user."""
    two = tmp_path_factory.mktemp("two_csv")
    for name in ("reach_01.csv", "reach_02.csv"):
        (two / name).write_text((csv_dir / name).read_text())
    out = tmp_path_factory.mktemp("session") / "ds"
    argv = ["--kinematics", str(two), "--seed", "3", "--out", str(out), "--user-seed", "7", "--cups", "3",
            "--frames", "30"]
    assert record_cli.main(argv) == 0
    return {"argv": argv, "out": out, "csv": two}


def _bow(xyz: np.ndarray) -> np.ndarray:
    """The path's largest deviation from its start->end chord (a vector perpendicular to it)."""
    chord = xyz[-1] - xyz[0]
    u = chord / np.linalg.norm(chord)
    rel = xyz - xyz[0]
    perp = rel - np.outer(rel @ u, u)
    return perp[int(np.argmax(np.linalg.norm(perp, axis=1)))], u


def test_export_writes_one_readable_csv_per_usable_trial(csv_dir):
    names = sorted(p.name for p in csv_dir.iterdir())
    assert names == [f"reach_{n:02d}.csv" for n in range(30) if n not in UNMEASURABLE]
    for name in names:
        kin = read_kinematics_csv(csv_dir / name)
        t, xyz = kin["t_s"], kin["xyz_m"]
        speed = np.linalg.norm(np.gradient(xyz, t, axis=0), axis=1)
        assert t[0] == 0.0 and np.allclose(np.diff(t), 0.005) and 1.2 < t[-1] < 2.5, name
        assert speed[:3].max() <= 0.06 * speed.max(), name  # starts at the onset: at rest
        assert speed[-1] <= 0.06 * speed.max(), name  # ends after the movement end
        assert 0.35 < np.linalg.norm(xyz[-1] - xyz[0]) < 0.55, name  # metres, the human task's reach
        assert 0.005 < kin["aperture_m"].min() and kin["aperture_m"].max() < 0.13, name


def test_vertical_mocap_axis_is_the_csv_z(csv_dir):
    ups, floors = [], []
    for path in sorted(csv_dir.glob("*.csv")):
        xyz = read_kinematics_csv(path)["xyz_m"]
        bow, u = _bow(xyz)
        up = np.array([0.0, 0.0, 1.0]) - u[2] * u  # room up, perpendicular to the chord
        ups.append(bow @ up / (np.linalg.norm(bow) * np.linalg.norm(up)))
        floors.append((xyz[:, 2] - xyz[0, 2]).min())
    assert sum(c > 0.5 for c in ups) >= 22, np.round(ups, 2)  # the bow goes up (lifts the hand)
    assert min(floors) > -0.002  # the hand starts resting: it never goes below its start height


def test_folder_mode_records_balanced_trials_of_one_user(session):
    index = json.loads((session["out"] / "index.json").read_text())
    assert index["trials"] == 2
    assert [e["kinematics"] for e in index["entries"]] == ["reach_01.csv", "reach_02.csv"]
    trials = [load_trial(session["out"] / e["file"]) for e in index["entries"]]
    assert all(t["source"] == "kinematics" and len(t["cup_positions_m"]) == 3 for t in trials)
    assert {t["user_style"]["name"] for t in trials} == {"user-seed-7"}
    assert trials[1]["scene_seed"] != trials[0]["scene_seed"]
    assert not np.array_equal(trials[1]["robot_rgb"], trials[0]["robot_rgb"])
    # trial i is generator mode's trial i (scene search, balanced target and grasp, user), other reach
    maker = TrialMaker(RecordConfig(out=Path("unused"), seed=3, trials=2, cups="3", user_seed=7, frames=2))
    try:
        generated = [maker.make(3, i) for i in range(2)]
    finally:
        maker.close()
    for t, g in zip(trials, generated):
        for key in ("scene_seed", "target_index", "grasp_type", "layout", "user_style"):
            assert t[key] == g[key], key
        np.testing.assert_array_equal(t["robot_rgb"], g["robot_rgb"])
    # the hand path is the CSV's, mapped onto the reach to the perceived target
    for t in trials:
        assert np.linalg.norm(t["grip_center_m"][-1] - t["perceived_target_m"]) < 0.1


def test_folder_mode_resumes(session):
    res = record_dataset(parse_args(session["argv"]), progress=False)
    assert res["recorded"] == 0 and res["skipped"] == 2
    assert [e["kinematics"] for e in res["index"]["entries"]] == ["reach_01.csv", "reach_02.csv"]


def test_folder_mode_bad_input_is_one_line(session, tmp_path, capfd):
    out = tmp_path / "ds"
    folder = ["--kinematics", session["csv"], "--seed", "3", "--out", out]
    refused(record_cli.main, [*folder, "--target", "1"], capfd, "sim.record", "--target", "folder")
    refused(record_cli.main, [*folder, "--trials", "3"], capfd, "sim.record", "--trials 3", "2 CSV files")
    (tmp_path / "empty").mkdir()
    refused(record_cli.main, ["--kinematics", tmp_path / "empty", "--seed", "3", "--out", out], capfd,
             "sim.record", "no .csv files")
    assert not out.exists()


def test_export_bad_input_is_one_line(tmp_path, capfd):
    out = tmp_path / "csv"
    refused(human_reach.main, ["--out", out, "--tsv", tmp_path / "missing.tsv"], capfd, "sim.human_reach",
             "missing.tsv", "no such file")
    (tmp_path / "junk.tsv").write_text("a\tb\n1\t2\n")
    refused(human_reach.main, ["--out", out, "--tsv", tmp_path / "junk.tsv"], capfd, "sim.human_reach",
             "junk.tsv", "cannot read")
    lines = human_reach.HUMAN_TSV.read_text().splitlines()[:200]  # trial 0 alone: its end is not measurable
    (tmp_path / "trial0.tsv").write_text("\n".join(lines) + "\n")
    refused(human_reach.main, ["--out", out, "--tsv", tmp_path / "trial0.tsv"], capfd, "sim.human_reach",
             "no usable trial")
    (tmp_path / "file").write_text("x\n")
    refused(human_reach.main, ["--out", tmp_path / "file"], capfd, "sim.human_reach", "--out", "not a folder")
    assert not out.exists()
