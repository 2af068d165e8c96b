"""``python -m scenarios.sweep``: the grid, re-runs, grid refusal, workers and Ray, bad input.

All but the last test inject fake trial / model / episode functions (``EpisodeFunctions``), so
no episode runs; the last runs one real tiny sweep end to end.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

import numpy as np
import pytest

from scenarios import pickup, sweep_config, sweep_runner
from scenarios.sweep import main
from scenarios.sweep_config import SweepConfig
from scenarios.sweep_files import Cell, record_key
from scenarios.sweep_runner import EpisodeFunctions
from sim.workers import WorkerDied
from tests.helpers import GREY, MPL_BLUE, MPL_ORANGE, curve_ends, fake_ray_module, line_rows, read_rgb


def fake_trials(cfg):
    """Each call makes new trials (``made``: which call), so a test can tell how often they were made."""
    made = uuid.uuid4().hex
    return [{"index": i, "seed": cfg.source.seed, "made": made} for i in range(cfg.source.trials)]


def fake_models(cfg):
    """Each load is a new set of models (``load``: which load; ``pid``: in which process)."""
    return {"estimator": cfg.estimator.name, "load": uuid.uuid4().hex, "pid": os.getpid()}


def fake_episode(trial, trial_index, mode, cfg, models):
    """Reactive takes 10 s + the trial index; the others save (1 - latency / 1 s) x th_target x 2 s."""
    assert trial["index"] == trial_index and models["estimator"] == cfg.estimator.name
    t = 10.0 + trial_index - (0.0 if mode == "reactive" else (1 - cfg.channel.latency_ms / 1000) * cfg.robot.th_target * 2)
    return {"mode": mode, "trial": trial_index, "success": True, "completion_s": np.float64(t), "commit_s": None,
            "commit_frame": None, "wrong_commits": 0, "retargets": 0, "wrong_cup_grasp": False, "reason": "picked",
            "wall_s": 0.0, "estimator": cfg.estimator.name, "model_load": models["load"], "pid": models["pid"],
            "trials_made": trial["made"], "latency_ms": cfg.channel.latency_ms, "jitter_ms": cfg.channel.jitter_ms, "seed": cfg.source.seed}


WHERE_KEYS = ("model_load", "pid", "trials_made")  # where and when an episode ran, not what it gave


def loads_per_process(recs: list[dict]) -> dict[tuple, int]:
    """How many times each process loaded each estimator's models."""
    loads: dict[tuple, set] = {}
    for r in recs:
        loads.setdefault((r["episode"]["pid"], r["episode"]["estimator"]), set()).add(r["episode"]["model_load"])
    return {k: len(v) for k, v in loads.items()}


def what_they_gave(recs: list[dict]) -> dict:
    """The records by key, without where and when they ran."""
    return {k: {**r, "episode": {e: v for e, v in r["episode"].items() if e not in WHERE_KEYS}}
            for k, r in by_key(recs).items()}


def no_trials(cfg):
    raise AssertionError("trials made")


def no_episode(trial, trial_index, mode, cfg, models):
    raise AssertionError(f"episode run: trial {trial_index} {mode}")


FAKE = EpisodeFunctions(fake_trials, fake_models, fake_episode)
NONE_RUN = EpisodeFunctions(fake_trials, fake_models, no_episode)


def records(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def by_key(recs: list[dict]) -> dict:
    return {record_key(r): r for r in recs}


def one_line_error(capfd, argv, fns=NONE_RUN) -> str:
    capfd.readouterr()
    try:
        rc = main([str(a) for a in argv], fns)
    except SystemExit as exc:  # argparse's
        rc = exc.code
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith("python -m scenarios.sweep: error: "), err
    return lines[0]


def test_every_cell_every_trial_once_and_summary(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["--out", str(out), "--latency-ms", "0", "500", "--th-target", "0.6", "0.8", "--trials", "3"],
                FAKE) == 0
    recs = records(out)
    assert len(recs) == len(by_key(recs)) == 2 * 2 * 3 * 2  # cells x trials x modes (default reactive proactive)
    assert len({r["episode"]["trials_made"] for r in recs}) == 1  # the trials made once, for every cell
    assert list(loads_per_process(recs).values()) == [1]  # the models loaded once
    assert {r["cell"]["estimator"] for r in recs} == {"auto"}  # pickup's default (gaze-fusion with gaze, else ien)
    assert all(r["episode"]["completion_s"] == pytest.approx(10 + r["trial"] - (r["mode"] != "reactive") * (
        1 - r["cell"]["latency_ms"] / 1000) * r["cell"]["th_target"] * 2) for r in recs)
    assert all(r["episode"]["th_target"] == r["cell"]["th_target"] for r in recs)  # as the pickup run writes it
    summary = json.loads((out / "summary.json").read_text())
    assert summary["grid"] == json.loads((out / "sweep.json").read_text())
    assert len(summary["cells"]) == 4
    for c in summary["cells"]:
        saved = (1 - c["cell"]["latency_ms"] / 1000) * c["cell"]["th_target"] * 2
        p = c["modes"]["proactive"]
        assert p["time_saved_vs_reactive_s"] == pytest.approx(saved)
        assert p["time_saved_vs_reactive_ci95_s"] == pytest.approx([saved, saved])  # the same saving every trial
        assert c["n_episodes"] == 6 and c["modes"]["reactive"]["completion_s"]["mean"] == pytest.approx(11.0)
    # the plot, read back as pixels: each threshold's saving falls from latency 0 to 500 ms as the fake's
    # (1 - latency / 1 s) x th_target x 2 s does, the higher threshold's line above, both above the grey zero
    img = read_rgb(out / "saving_vs_latency_proactive.png")
    assert line_rows(img, GREY), "no zero line"
    zero = float(np.mean(line_rows(img, GREY)))
    (blue_0, blue_500), (orange_0, orange_500) = curve_ends(img, MPL_BLUE), curve_ends(img, MPL_ORANGE)
    height = {name: zero - row for name, row in (("0.6 at 0", blue_0), ("0.6 at 500", blue_500),
                                                  ("0.8 at 0", orange_0), ("0.8 at 500", orange_500))}
    assert height["0.6 at 0"] / height["0.6 at 500"] == pytest.approx(1.2 / 0.6, rel=0.05), height
    assert height["0.8 at 0"] / height["0.8 at 500"] == pytest.approx(1.6 / 0.8, rel=0.05), height
    assert height["0.8 at 0"] / height["0.6 at 0"] == pytest.approx(1.6 / 1.2, rel=0.05), height
    printed = capsys.readouterr().out
    assert "latency 500 ms, jitter 20 ms, th_target 0.8, auto (depth-ao) (6 episodes)" in printed
    assert printed.count("proactive ") >= 4


def test_rerun_skips_finished_episodes_and_a_torn_last_line(tmp_path):
    out = tmp_path / "sweep"
    argv = ["--out", str(out), "--trials", "2", "--modes", "reactive", "oracle"]
    assert main(argv, FAKE) == 0
    first = (out / "episodes.jsonl").read_text()
    assert main(argv, EpisodeFunctions(no_trials, fake_models, no_episode)) == 0  # nothing to run, no trials made
    assert (out / "episodes.jsonl").read_text() == first
    lines = first.splitlines(keepends=True)
    (out / "episodes.jsonl").write_text("".join(lines[:-1]) + lines[-1][:20])  # killed while writing the last one
    assert main(argv, FAKE) == 0
    assert what_they_gave(records(out)) == what_they_gave([json.loads(line) for line in lines])
    assert len(records(out)) == len(lines)


def test_folder_of_another_grid_is_refused_naming_the_flag(tmp_path, capfd):
    out = tmp_path / "sweep"
    assert main(["--out", str(out), "--trials", "1"], FAKE) == 0
    line = one_line_error(capfd, ["--out", out, "--trials", "1", "--latency-ms", "150", "300"])
    assert "another grid: --latency-ms is 150 there, 150 300 here" in line, line
    assert "--trials is 1 there, 2 here" in one_line_error(capfd, ["--out", out, "--trials", "2"])
    assert "--modes" in one_line_error(capfd, ["--out", out, "--trials", "1", "--modes", "reactive"])
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "episodes.jsonl").write_text("")
    assert "no sweep.json" in one_line_error(capfd, ["--out", tmp_path / "other"])


@pytest.mark.parametrize("argv,needle", [
    (["--modes", "reactive", "bogus"], "--modes: unknown mode 'bogus'"),
    (["--th-target", "0.6", "1.5"], "--th-target 1.5: must be in (0, 1)"),
    (["--th-target", "0"], "--th-target 0.0: must be in (0, 1)"),
    (["--latency-ms", "-5"], "argument --latency-ms: must be >= 0"),
    (["--estimator", "ien", "nope"], "--estimator nope: unknown estimator 'nope'"),
    (["--estimator", "no_such_module_xyz:Estimator"], "cannot import no_such_module_xyz"),
    (["--estimator", "tests.scenarios.bad_estimators:Missing"], "has no class Missing"),
    (["--estimator", "random", "--seed", "-1"], "--estimator random needs --seed >= 0"),
    (["--checkpoint", "/no/such/checkpoint"], "--checkpoint /no/such/checkpoint: no such folder"),
    (["--latency-ms", "150", "150"], "--latency-ms: 150.0 given twice"),
    (["--workers", "0"], "argument --workers"),
    (["--ray", "local", "--workers", "2"], "--ray and --workers"),
])
def test_bad_input_is_one_line_and_runs_nothing(tmp_path, capfd, argv, needle):
    line = one_line_error(capfd, ["--out", tmp_path / "sweep", *argv])
    assert needle in line, line
    assert not (tmp_path / "sweep").exists()


def test_out_file_message(tmp_path, capfd):
    (tmp_path / "file").write_text("x")
    line = one_line_error(capfd, ["--out", tmp_path / "file"])
    assert f"--out {tmp_path / 'file'} exists and is not a folder" in line, line


def dying_episode(trial, trial_index, mode, cfg, models):
    if trial_index == 1:
        os._exit(9)  # a worker process killed, or crashed in native code
    return fake_episode(trial, trial_index, mode, cfg, models)


def test_a_worker_that_dies_stops_the_sweep(tmp_path):
    """Not a wait for results that never come: an error naming the workers' exit codes (a re-run
    goes on from the records that reached the folder)."""
    with pytest.raises(WorkerDied, match=r"exit codes \[.*9"):
        main(["--out", str(tmp_path / "sweep"), "--estimator", "uniform", "--trials", "3", "--workers", "2"],
             EpisodeFunctions(fake_trials, fake_models, dying_episode))


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc, a folder no one can create files in")
def test_out_folder_that_cannot_be_created_is_one_line(capfd):
    """(As a new user tried it: a traceback before; even root cannot make folders in /proc.)"""
    line = one_line_error(capfd, ["--out", "/proc/no-such/sweep"])
    assert "--out /proc/no-such/sweep: cannot write there, folder /proc is not writable" in line, line


def test_two_workers_give_the_records_of_one(tmp_path):
    argv = ["--latency-ms", "100", "400", "--estimator", "uniform", "nearest", "--trials", "3"]
    assert main(["--out", str(tmp_path / "one"), *argv], FAKE) == 0
    assert main(["--out", str(tmp_path / "two"), *argv, "--workers", "2"], FAKE) == 0
    one, two = records(tmp_path / "one"), records(tmp_path / "two")
    assert len(one) == 2 * 2 * 3 * 2 and what_they_gave(one) == what_they_gave(two)
    assert set(loads_per_process(two).values()) == {1}  # each worker loads each estimator's models once
    assert os.getpid() not in {r["episode"]["pid"] for r in two}  # (run in the workers)
    s1, s2 = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("one", "two"))
    assert s1 == s2


def test_ray_runs_the_same_per_episode_function(tmp_path, monkeypatch):
    calls: dict = {}
    monkeypatch.setitem(__import__("sys").modules, "ray", fake_ray_module(calls))
    monkeypatch.setattr(sweep_config, "ray_available", lambda: True)
    argv = ["--th-target", "0.5", "0.7", "--trials", "2"]
    assert main(["--out", str(tmp_path / "ray"), *argv, "--ray", "local"], FAKE) == 0
    assert calls["remote"] == [sweep_runner.EpisodeRunner] and calls["init"] == ["local"] and calls["shutdown"] == [True]
    assert main(["--out", str(tmp_path / "here"), *argv], FAKE) == 0
    assert what_they_gave(records(tmp_path / "ray")) == what_they_gave(records(tmp_path / "here"))
    assert list(loads_per_process(records(tmp_path / "ray")).values()) == [1]  # the actor keeps its models


def test_ray_not_installed_says_how_to_install(tmp_path, capfd, monkeypatch):
    monkeypatch.setattr(sweep_config, "ray_available", lambda: False)
    line = one_line_error(capfd, ["--out", tmp_path / "sweep", "--ray", "auto"])
    assert line.endswith('--ray needs Ray, which is not installed: pip install -e ".[cluster]" (or pip install '
                         '"ray>=2.9")'), line
    assert not (tmp_path / "sweep").exists()


def test_a_cell_runs_with_the_pickup_runs_settings(tmp_path):
    ck = tmp_path / "ck"
    cfg = SweepConfig(out=tmp_path, latency_ms=[300.0], jitter_ms=[5.0], th_target=[0.8], estimator=["ien"],
                      checkpoint=[ck], modes=["reactive", "proactive"], trials=4, seed=7, recordings=tmp_path / "r")
    (cell,) = cfg.cells()
    assert cfg.pickup_config(cell) == pickup.parse_args([
        "--compare", "--reactive", "--proactive", "--latency-ms", "300", "--jitter-ms", "5", "--th-target", "0.8",
        "--checkpoint", str(ck), "--trials", "4", "--seed", "7", "--recordings", str(tmp_path / "r"), "--estimator", "ien"])
    one = SweepConfig(out=tmp_path, estimator=["random"], modes=["proactive"])
    assert one.pickup_config(one.cells()[0]) == pickup.parse_args(["--proactive", "--estimator", "random"])


def test_checkpoint_is_an_axis_of_the_ien_only(tmp_path):
    cfg = SweepConfig(out=tmp_path, estimator=["ien", "uniform"], checkpoint=[Path("a"), Path("b")])
    assert [(c.estimator, c.checkpoint) for c in cfg.cells()] == [("ien", "a"), ("ien", "b"), ("uniform", None)]
    assert Cell(150.0, 20.0, 0.6, "uniform", None).label() == "latency 150 ms, jitter 20 ms, th_target 0.6, uniform"


@pytest.mark.slow  # full pickup episodes
def test_one_real_tiny_sweep(tmp_path):
    """End to end with the real trials, models and episode: one fresh reach, reactive."""
    out = tmp_path / "sweep"
    assert main(["--out", str(out), "--modes", "reactive", "--trials", "1"]) == 0
    (rec,) = records(out)
    assert rec["cell"] == {"latency_ms": 150.0, "jitter_ms": 20.0, "th_target": 0.6, "estimator": "auto",
                           "checkpoint": str(pickup.PickupConfig().estimator.checkpoint)}
    ep = rec["episode"]
    assert (ep["mode"], ep["trial"]) == ("reactive", 0) and ep["success"], ep["reason"]
    assert {"safety", "control", "completion_s", "confirmation_sent_s"} <= set(ep)
    (cell,) = json.loads((out / "summary.json").read_text())["cells"]
    assert cell["modes"]["reactive"]["completion_s"]["mean"] == pytest.approx(ep["completion_s"])
    assert not list(out.glob("*.png"))  # one mode: no saving to plot


# ----------------------------------------------------------------------------- real episodes in workers
REAL_GRID = ["--latency-ms", "0", "300", "--th-target", "0.6", "--modes", "proactive", "--trials", "1", "--seed", "100",
             "--estimator", "ien"]  # (the IEN: seed 100's trial re-targets with it)


def real_records(out: Path) -> dict:
    """A real sweep's records by (cell, trial, mode), without their wall-clock fields."""
    from tests.golden import without_wall

    return {(json.dumps(r["cell"], sort_keys=True), r["trial"], r["mode"]): without_wall(r) for r in records(out)}


@pytest.fixture(scope="module")
def one_worker_sweep(tmp_path_factory) -> dict:
    """Two cells of one proactive episode each (seed 100's trial re-targets), run in this process."""
    out = tmp_path_factory.mktemp("sweep") / "one"
    assert main(["--out", str(out), *REAL_GRID, "--workers", "1"]) == 0
    got = real_records(out)
    assert len(got) == 2 and all(r["episode"]["success"] for r in got.values())
    assert all(r["episode"]["control"]["plans_ahead"] >= 1 for r in got.values())  # the IEN's plans ahead
    return got


@pytest.mark.slow  # four real proactive episodes
def test_real_episodes_in_two_workers_give_the_records_of_one(one_worker_sweep, tmp_path):
    """A worker process plans its episodes' goals ahead itself (a daemonic process starts no
    child): the same plans, so the same records, the plans-ahead count included."""
    assert main(["--out", str(tmp_path / "two"), *REAL_GRID, "--workers", "2"]) == 0
    assert real_records(tmp_path / "two") == one_worker_sweep


@pytest.mark.slow  # a local Ray and two real proactive episodes
def test_real_episodes_on_ray_give_the_records_of_one_worker(one_worker_sweep, tmp_path):
    pytest.importorskip("ray", reason='needs the [cluster] extra: pip install -e ".[cluster]"')
    assert main(["--out", str(tmp_path / "ray"), *REAL_GRID, "--ray", "local"]) == 0
    assert real_records(tmp_path / "ray") == one_worker_sweep
