"""Bad input to the command lines: exit code 2 and exactly one line on stderr that names the
problem (``python -m MODULE: error: ...``), no traceback, and no work done first.

Each command's ``main(argv)`` is called in-process; ``capfd`` (file-descriptor capture) also
sees what native code (OpenCV, PyBullet) writes to stderr. One ``python -m`` run per sim
command checks the real entry point as well.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.recording import save_trial
from tests.helpers import make_trial, refused

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Inputs shared by the cases: a valid recording, files that are not one, a capture folder
    and the scene.json it belongs to, a file to put an unwritable path below."""
    d = tmp_path_factory.mktemp("bad_input")
    f = {"dir": d}
    f["recording"] = save_trial(d / "ok.npz", make_trial(0))
    f["plain_file"] = d / "plain.txt"
    f["plain_file"].write_text("not a recording\n")
    np.savez(d / "other.npz", rgb=np.zeros((2, 2, 3), np.uint8))  # a zip of arrays, not a recording
    f["other_npz"] = d / "other.npz"
    np.save(d / "array.npy", np.zeros(4))
    (d / "array.npz").write_bytes((d / "array.npy").read_bytes())  # a .npy under a .npz name
    f["npy_as_npz"] = d / "array.npz"
    raw = f["recording"].read_bytes()
    (d / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    f["truncated"] = d / "truncated.npz"
    with np.load(f["recording"]) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["target_index"] = np.array(9)
    np.savez(d / "bad_target.npz", **arrays)
    f["bad_field"] = d / "bad_target.npz"

    cap = d / "capture"
    (cap / "depth").mkdir(parents=True)
    for i in range(3):
        cv2.imwrite(str(cap / "depth" / f"{i:04d}.png"), np.full((60, 80), 500 + 10 * i, np.uint16))
    f["capture"] = cap
    from sim.scene import SceneConfig, TableScene

    with TableScene(SceneConfig(n_cups=2)) as scene:
        info = scene.scene_json(scene.reset(8))
    f["scene_info"] = info
    f["scene"] = d / "scene.json"
    f["scene"].write_text(json.dumps(info))
    f["csv"] = d / "reach.csv"
    f["csv"].write_text("t_s,x_m,y_m,z_m,aperture_m\n0,0,0,0,0.05\n0.5,0.1,0.05,0.1,0.08\n1.0,0.2,0.1,0.2,0.06\n")
    return f


def _path(files, spec: str):
    """'{key}' or '{key}/rest' -> a path under the fixture's files; anything else as it is."""
    if spec.startswith("{"):
        key, _, rest = spec[1:].partition("}")
        base = files[key]
        return str(base / rest.lstrip("/")) if rest else str(base)
    return spec


# ----------------------------------------------------------------------------- sim.replay
REPLAY_CASES = {
    "missing file": (["{dir}/missing.npz", "--out", "{dir}/v.mp4"], ["does not exist"]),
    "a folder, not a file": (["{dir}", "--out", "{dir}/v.mp4"], ["folder"]),
    "a text file": (["{plain_file}", "--out", "{dir}/v.mp4"], ["not a readable .npz"]),
    "a .npy under a .npz name": (["{npy_as_npz}", "--out", "{dir}/v.mp4"], ["not a readable .npz"]),
    "an npz that is not a recording": (["{other_npz}", "--out", "{dir}/v.mp4"], ["format_version"]),
    "a truncated (corrupt) npz": (["{truncated}", "--out", "{dir}/v.mp4"], ["not a readable .npz"]),
    "a recording with a bad field": (["{bad_field}", "--out", "{dir}/v.mp4"], ["target_index"]),
    "--out below a file": (["{recording}", "--out", "{plain_file}/v.mp4"], ["--out", "cannot write"]),
    "--out a folder": (["{recording}", "--out", "{dir}"], ["--out", "folder"]),
    "--out not a video name": (["{recording}", "--out", "{dir}/v.txt"], ["--out", ".mp4"]),
    "--scale 0": (["{recording}", "--out", "{dir}/v.mp4", "--scale", "0"], ["--scale"]),
    "--scale -2": (["{recording}", "--out", "{dir}/v.mp4", "--scale", "-2"], ["--scale"]),
    "--scale 1000": (["{recording}", "--out", "{dir}/v.mp4", "--scale", "1000"], ["--scale"]),
    "--scale x": (["{recording}", "--out", "{dir}/v.mp4", "--scale", "x"], ["--scale"]),
    "no --out": (["{recording}"], ["--out"]),
}


@pytest.mark.parametrize("case", REPLAY_CASES)
def test_replay_bad_input(case, files, capfd):
    from sim.replay import main

    argv, needles = REPLAY_CASES[case]
    refused(main, [_path(files, a) for a in argv], capfd, "sim.replay", *needles)
    assert not (files["dir"] / "v.mp4").exists()


# ----------------------------------------------------------------------------- sim.record
GEN = ["--trials", "2", "--seed", "1", "--out", "{dir}/dataset"]
KIN = ["--seed", "1", "--target", "0", "--out", "{dir}/k.npz", "--kinematics"]
RECORD_CSV = {  # kinematics files that are not one
    "empty.csv": "",
    "columns.csv": "t_s,x_m,y_m\n0,0,0\n1,1,1\n",
    "one_row.csv": "t_s,x_m,y_m,z_m,aperture_m\n0,0,0,0,0.05\n",
    "time.csv": "t_s,x_m,y_m,z_m,aperture_m\n0,0,0,0,0.05\n0,0.1,0,0,0.05\n",
    "aperture.csv": "t_s,x_m,y_m,z_m,aperture_m\n0,0,0,0,0.05\n1,0.1,0,0,0.9\n",
    "text.csv": "t_s,x_m,y_m,z_m,aperture_m\n0,a,b,c,d\n1,2,3\n",
}
RECORD_CASES = {
    "--seed -1": (["--trials", "2", "--seed", "-1", "--out", "{dir}/dataset"], ["--seed"]),
    "--seed x": (["--trials", "2", "--seed", "x", "--out", "{dir}/dataset"], ["--seed"]),
    "no --seed": (["--trials", "2", "--out", "{dir}/dataset"], ["--seed"]),
    "--trials 0": (["--trials", "0", "--seed", "1", "--out", "{dir}/dataset"], ["--trials"]),
    "--trials -3": (["--trials", "-3", "--seed", "1", "--out", "{dir}/dataset"], ["--trials"]),
    "--cups 4": ([*GEN, "--cups", "4"], ["--cups"]),
    "--cups 1-3": ([*GEN, "--cups", "1-3"], ["--cups"]),
    "--cups x": ([*GEN, "--cups", "x"], ["--cups"]),
    "--user nobody": ([*GEN, "--user", "nobody"], ["nobody"]),
    "--user and --population": ([*GEN, "--user", "ana", "--population"], ["--population"]),
    "--user-seed -1": ([*GEN, "--user-seed", "-1"], ["--user-seed"]),
    "--workers 0": ([*GEN, "--workers", "0"], ["--workers"]),
    "--frames 0": ([*GEN, "--frames", "0"], ["--frames"]),
    "--fps 0": ([*GEN, "--fps", "0"], ["--fps"]),
    "--fps nan": ([*GEN, "--fps", "nan"], ["--fps"]),
    "--fps inf": ([*GEN, "--fps", "inf"], ["--fps"]),
    "--hand-size 80x70": ([*GEN, "--hand-size", "80x70"], ["--hand-size", "4:3"]),
    "--hand-size abc": ([*GEN, "--hand-size", "abc"], ["--hand-size"]),
    "--out is a file": (["--trials", "2", "--seed", "1", "--out", "{plain_file}"], ["--out", "not a folder"]),
    "--out below a file": (["--trials", "2", "--seed", "1", "--out", "{plain_file}/ds"], ["--out", "cannot write"]),
    "--target without --kinematics": ([*GEN, "--target", "0"], ["--target"]),
    "kinematics: missing CSV": ([*KIN, "{dir}/missing.csv"], ["missing.csv", "no such file"]),
    "kinematics: CSV is a folder": ([*KIN, "{dir}"], ["folder"]),
    "kinematics: a recording, not a CSV": ([*KIN, "{recording}"], ["ok.npz", "not a CSV"]),
    "kinematics: empty CSV": ([*KIN, "{dir}/empty.csv"], ["empty"]),
    "kinematics: missing columns": ([*KIN, "{dir}/columns.csv"], ["missing column"]),
    "kinematics: one row": ([*KIN, "{dir}/one_row.csv"], ["2 rows"]),
    "kinematics: time stands still": ([*KIN, "{dir}/time.csv"], ["t_s must increase"]),
    "kinematics: aperture out of range": ([*KIN, "{dir}/aperture.csv"], ["aperture_m"]),
    "kinematics: ragged, non-numeric rows": ([*KIN, "{dir}/text.csv"], ["text.csv"]),
    "kinematics: no --target": (["--seed", "1", "--out", "{dir}/k.npz", "--kinematics", "{csv}"], ["--target"]),
    "kinematics: --target 5": (["--seed", "1", "--target", "5", "--out", "{dir}/k.npz", "--kinematics", "{csv}"],
                               ["--target 5"]),
    "kinematics: --target -1": (["--seed", "1", "--target", "-1", "--out", "{dir}/k.npz", "--kinematics", "{csv}"],
                                ["--target -1"]),
    "kinematics: --out not .npz": (["--seed", "1", "--target", "0", "--out", "{dir}/k.txt", "--kinematics", "{csv}"],
                                   ["--out", ".npz"]),
    "kinematics: --out below a file": (["--seed", "1", "--target", "0", "--out", "{plain_file}/k.npz",
                                        "--kinematics", "{csv}"], ["--out", "cannot write"]),
}


@pytest.mark.parametrize("case", RECORD_CASES)
def test_record_bad_input(case, files, capfd, monkeypatch):
    from sim import record

    for name, text in RECORD_CSV.items():
        (files["dir"] / name).write_text(text)

    def no_recording(*args, **kwargs):
        raise AssertionError("bad input reached the recorder")

    monkeypatch.setattr(record, "TrialMaker", no_recording)  # nothing is rendered for bad input
    monkeypatch.setattr(record, "record_dataset", no_recording)
    argv, needles = RECORD_CASES[case]
    refused(record.main, [_path(files, a) for a in argv], capfd, "sim.record", *needles)
    assert not (files["dir"] / "dataset").exists() and not (files["dir"] / "k.npz").exists()


# ----------------------------------------------------------------------------- sim.import_frames
def _scene_variant(files, name: str, change) -> str:
    info = json.loads(json.dumps(files["scene_info"]))
    info = change(info)
    path = files["dir"] / f"scene_{name}.json"
    path.write_text(json.dumps(info))
    return str(path)


def _moved_cup(info):
    info["cups"][0]["position_m"][0] += 0.05
    return info


SCENE_VARIANTS = {
    "a list": lambda info: [info],
    "no cups": lambda info: {k: v for k, v in info.items() if k != "cups"},
    "a cup without a position": lambda info: {**info, "cups": [{"index": 0}, info["cups"][1]]},
    "cups not a list": lambda info: {**info, "cups": 2},
    "negative seed": lambda info: {**info, "seed": -3},
    "seed not a number": lambda info: {**info, "seed": "eight"},
    "n_cups 7": lambda info: {**info, "config": {**info["config"], "n_cups": 7}},
    "unknown config field": lambda info: {**info, "config": {**info["config"], "bogus": 1}},
    "config value of the wrong type": lambda info: {**info, "config": {**info["config"], "image_width": "wide"}},
    "one cup too many": lambda info: {**info, "cups": info["cups"] + [info["cups"][0]]},
    "a cup moved (other simulator)": _moved_cup,
}
IMPORT_OK = ["{capture}", "--scene", "{scene}", "--target", "0", "--out", "{dir}/imported.npz"]
IMPORT_CASES = {
    "missing capture folder": (["{dir}/nowhere", *IMPORT_OK[1:]], ["nowhere", "does not exist"]),
    "capture is a file": (["{plain_file}", *IMPORT_OK[1:]], ["plain.txt", "not a folder"]),
    "capture without depth frames": (["{dir}", *IMPORT_OK[1:]], ["no depth frames"]),
    "missing --scene file": ([*IMPORT_OK[:2], "{dir}/missing.json", *IMPORT_OK[3:]], ["missing.json", "no such file"]),
    "--scene is not JSON": ([*IMPORT_OK[:2], "{plain_file}", *IMPORT_OK[3:]], ["plain.txt", "not valid JSON"]),
    "--scene is a recording": ([*IMPORT_OK[:2], "{recording}", *IMPORT_OK[3:]], ["ok.npz", "not a scene.json"]),
    "--scene is a folder": ([*IMPORT_OK[:2], "{dir}", *IMPORT_OK[3:]], ["--scene", "folder"]),
    "--target 2 of 2 cups": ([*IMPORT_OK[:4], "2", *IMPORT_OK[5:]], ["--target 2"]),
    "--target -1": ([*IMPORT_OK[:4], "-1", *IMPORT_OK[5:]], ["--target"]),
    "--target x": ([*IMPORT_OK[:4], "x", *IMPORT_OK[5:]], ["--target"]),
    "--fps 0": ([*IMPORT_OK, "--fps", "0"], ["--fps"]),
    "--fps nan": ([*IMPORT_OK, "--fps", "nan"], ["--fps"]),
    "--hand-size 80x70": ([*IMPORT_OK, "--hand-size", "80x70"], ["--hand-size", "4:3"]),
    "--hand-size abc": ([*IMPORT_OK, "--hand-size", "abc"], ["--hand-size"]),
    "--hand-size 8x6": ([*IMPORT_OK, "--hand-size", "8x6"], ["--hand-size", "out of range"]),
    "--out below a file": ([*IMPORT_OK[:6], "{plain_file}/x.npz"], ["--out", "cannot write"]),
    "--out a folder": ([*IMPORT_OK[:6], "{dir}"], ["--out", "folder"]),
    "--out not .npz": ([*IMPORT_OK[:6], "{dir}/imported.txt"], ["--out", ".npz"]),
    "no --scene": ([IMPORT_OK[0], *IMPORT_OK[3:]], ["--scene"]),
}


@pytest.mark.parametrize("case", IMPORT_CASES)
def test_import_frames_bad_input(case, files, capfd):
    from sim.import_frames import main

    argv, needles = IMPORT_CASES[case]
    refused(main, [_path(files, a) for a in argv], capfd, "sim.import_frames", *needles)
    assert not (files["dir"] / "imported.npz").exists()


@pytest.mark.parametrize("variant", SCENE_VARIANTS)
def test_import_frames_refuses_a_scene_json_that_is_not_one(variant, files, capfd):
    from sim.import_frames import main

    scene = _scene_variant(files, variant.replace(" ", "_"), SCENE_VARIANTS[variant])
    argv = [_path(files, a) for a in IMPORT_OK]
    argv[2] = scene
    refused(main, argv, capfd, "sim.import_frames", "scene")
    assert not (files["dir"] / "imported.npz").exists()


@pytest.mark.parametrize("frames", ["8-bit", "junk", "count"])
def test_import_frames_refuses_bad_capture_frames(frames, files, capfd, tmp_path):
    from sim.import_frames import main

    cap = tmp_path / "cap"
    (cap / "depth").mkdir(parents=True)
    for i in range(3):
        cv2.imwrite(str(cap / "depth" / f"{i:04d}.png"), np.full((60, 80), 500, np.uint16))
    if frames == "8-bit":
        cv2.imwrite(str(cap / "depth" / "0001.png"), np.full((60, 80), 50, np.uint8))
        needles = ["0001.png", "16-bit"]
    elif frames == "junk":
        (cap / "depth" / "0002.png").write_bytes(b"not a png")
        needles = ["0002.png", "16-bit"]
    else:
        (cap / "rgb").mkdir()
        cv2.imwrite(str(cap / "rgb" / "0000.png"), np.zeros((60, 80, 3), np.uint8))
        needles = ["3 depth frames but 1 colour"]
    argv = [_path(files, a) for a in IMPORT_OK]
    argv[0] = str(cap)
    refused(main, argv, capfd, "sim.import_frames", *needles)


# ----------------------------------------------------------------------------- the real entry points
@pytest.mark.parametrize("module,argv,needle", [
    ("sim.replay", ["{truncated}", "--out", "{dir}/v.mp4"], "not a readable .npz"),
    ("sim.record", ["--trials", "1", "--seed", "-1", "--out", "{dir}/dataset"], "--seed"),
    ("sim.import_frames", ["{capture}", "--scene", "{plain_file}", "--target", "0", "--out", "{dir}/i.npz"],
     "not valid JSON"),
])
def test_python_dash_m_gives_one_line(module, argv, needle, files):
    r = subprocess.run([sys.executable, "-m", module, *[_path(files, a) for a in argv]], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    lines = [line for line in r.stderr.splitlines() if "pybullet build time" not in line]  # (pybullet's import banner)
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr
    assert lines[0].startswith(f"python -m {module}: error: ")


# ----------------------------------------------------------------------------- control.demo
DEMO = ["--seed", "1", "--affordance", "wrap"]
DEMO_CASES = {
    "--seed x": (["--seed", "x", "--cup", "0", "--affordance", "wrap"], ["--seed"]),
    "no --seed": (["--cup", "0", "--affordance", "wrap"], ["--seed"]),
    "--cup 5 of 2": ([*DEMO, "--cup", "5"], ["--cup 5"]),
    "--cup -1": ([*DEMO, "--cup", "-1"], ["--cup"]),
    "--cup 2 of --cups 2": ([*DEMO, "--cup", "2", "--cups", "2"], ["--cup 2"]),
    "--cup x": ([*DEMO, "--cup", "x"], ["--cup"]),
    "--cups 4": ([*DEMO, "--cup", "0", "--cups", "4"], ["--cups"]),
    "--cups x": ([*DEMO, "--cup", "0", "--cups", "x"], ["--cups"]),
    "--affordance pinch": (["--seed", "1", "--cup", "0", "--affordance", "pinch"], ["--affordance"]),
    "--retarget-at alone": ([*DEMO, "--cup", "0", "--retarget-at", "1"], ["--retarget-cup"]),
    "--retarget-at -1": ([*DEMO, "--cup", "0", "--retarget-at", "-1", "--retarget-cup", "1"], ["--retarget-at"]),
    "--retarget-cup 7": ([*DEMO, "--cup", "0", "--retarget-at", "1", "--retarget-cup", "7"], ["--retarget-cup 7"]),
    "--video below a file": ([*DEMO, "--cup", "0", "--video", "{plain_file}/v.mp4"], ["v.mp4"]),
}
DEMO_MORE_CASES = {  # (name: argv, what the line must name, what the code did before it refused these)
    "--seed -1": (["--seed", "-1", "--cup", "0", "--affordance", "wrap"], ["--seed"],
                  "the error reads 'expected non-negative integer' (numpy's), without naming --seed"),
    "--retarget-at nan": ([*DEMO, "--cup", "0", "--retarget-at", "nan", "--retarget-cup", "1"], ["--retarget-at"],
                          "nan passes the '< 0' test and the pick runs (exit 0)"),
    "--retarget-at inf": ([*DEMO, "--cup", "0", "--retarget-at", "inf", "--retarget-cup", "1"], ["--retarget-at"],
                          "inf is accepted and the pick runs"),
    "--json below a file": ([*DEMO, "--cup", "0", "--json", "{plain_file}/r.json"], ["--json"],
                            "--json is written after the pick: FileExistsError traceback"),
    "--json a folder": ([*DEMO, "--cup", "0", "--json", "{dir}"], ["--json"],
                        "--json is written after the pick: IsADirectoryError traceback"),
    "--video not a video name": ([*DEMO, "--cup", "0", "--video", "{dir}/v.txt"], ["--video"],
                                 "OpenCV prints its own multi-line warning to stderr before the error line"),
}


def _demo_cases():
    for name, (argv, needles) in DEMO_CASES.items():
        yield pytest.param(argv, needles, id=name)
    for name, (argv, needles, _why) in DEMO_MORE_CASES.items():
        yield pytest.param(argv, needles, id=name)


@pytest.fixture()
def no_pick(monkeypatch):
    """control.demo without planning or execution: PickExecutor.run asserts that the input was
    good (the bad-input cases must stop before it) and returns a bare report. (Only a path that
    is written after the pick, --json, reaches it legitimately.)"""
    try:
        from control import executor
    except ImportError:  # (moved in a rewrite: the cases then run the real executor)
        return

    class NoPick:
        def __init__(self, *args, **kwargs):
            pass

        def run(self, *args, **kwargs):
            return {"success": True}

    monkeypatch.setattr(executor, "PickExecutor", NoPick, raising=False)


@pytest.mark.parametrize("argv,needles", _demo_cases())
def test_demo_bad_input(argv, needles, files, capfd, no_pick):
    from control import demo

    refused(demo.main, [_path(files, a) for a in argv], capfd, "control.demo", *needles)


# ----------------------------------------------------------------------------- control.experience
EXPERIENCE_CASES = {  # (name: argv, what the line must name, what the code did before it refused these)
    "--scenes x": (["--scenes", "x"], ["--scenes"], "plain argparse: a usage block before the error line"),
    "--scenes 0": (["--scenes", "0"], ["--scenes"], "not refused: builds (and writes) an empty experience"),
    "--scenes -2": (["--scenes", "-2"], ["--scenes"], "not refused: builds (and writes) an empty experience"),
    "--first-seed -1": (["--first-seed", "-1"], ["--first-seed"], "not refused: the build fails on a negative seed"),
    "--first-seed x": (["--first-seed", "x"], ["--first-seed"], "plain argparse: a usage block before the error"),
    "--max-chains 0": (["--max-chains", "0"], ["--max-chains"], "ap.error of plain argparse: usage block + error"),
    "--max-chains 65": (["--max-chains", "65"], ["--max-chains"], "ap.error of plain argparse: usage block + error"),
    "--out below a file": (["--out", "{plain_file}/exp.json"], ["--out"],
                           "--out is first written after the whole build: traceback then"),
    "--out a folder": (["--out", "{dir}"], ["--out"], "--out is first written after the whole build: traceback then"),
    "--out an existing file that is not an experience file": (
        ["--out", "{plain_file}"], ["--out", "experience"],
        "an existing file that is not a via-experience file would be overwritten after the build"),
}


@pytest.mark.parametrize("argv,needles", [
    pytest.param(argv, needles, id=name) for name, (argv, needles, _why) in EXPERIENCE_CASES.items()])
def test_experience_bad_input(argv, needles, files, capfd, monkeypatch):
    from control import experience

    def no_build(*args, **kwargs):
        raise AssertionError("bad input reached the build (hours of planning)")

    monkeypatch.setattr(experience, "build", no_build, raising=False)
    if "--out" not in argv:  # never the shipped file
        argv = [*argv, "--out", "{dir}/experience.json"]
    before = files["plain_file"].read_text()
    refused(experience.main, [_path(files, a) for a in argv], capfd, "control.experience", *needles)
    assert files["plain_file"].read_text() == before and not (files["dir"] / "experience.json").exists()
