"""``python -m scenarios.pickup --estimator``: bad input is one line on stderr and exit code 2."""

import json

import pytest

from scenarios.pickup import PickupConfig, load_trials, main

BAD = "tests.scenarios.bad_estimators"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """One fresh reach (seed 0, trial 0) saved once, so each episode below skips making it."""
    from sim.recording import save_trial

    path = tmp_path_factory.mktemp("estimator_cli") / "trial_0000.npz"
    save_trial(path, load_trials(PickupConfig.of(trials=1, seed=0))[0])
    return path


def one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("spec,needle", [
    ("bogus", "unknown estimator 'bogus'"),
    ("no_such_module_xyz:Estimator", "cannot import no_such_module_xyz"),
    (f"{BAD}:Missing", "has no class Missing"),
])
def test_bad_estimator_name(capsys, spec, needle):
    line = one_line_error(capsys, ["--proactive", "--estimator", spec])
    assert line.startswith(f"python -m scenarios.pickup: error: --estimator {spec}: ") and needle in line, line


@pytest.mark.parametrize("cls,needle", [
    ("WrongLength", "4 probabilities for 3 cup boxes"),
    ("ReturnsNaN", "must be finite"),
    ("Negative", "negative probability -0.5 for cup 0"),
    ("SumsToThree", "summing to 3.000"),
])
def test_bad_estimator_output(capsys, recording, cls, needle):
    line = one_line_error(capsys, ["--proactive", "--trials", "1", "--affordance", "oracle", "--recordings",
                                   str(recording), "--estimator", f"{BAD}:{cls}"])
    assert f"--estimator {BAD}:{cls}, hand frame 1: step returned" in line and needle in line, line


@pytest.mark.slow  # full pickup episodes
def test_uniform_makes_proactive_act_as_reactive(capsys, recording, tmp_path):
    out = tmp_path / "uniform.json"
    # (on the paused clock: on the charged one the plan-ahead worker has the confirmed cup's plan
    # ready, so proactive starts sooner after the confirmation than reactive, which plans then)
    assert main(["--proactive", "--trials", "1", "--recordings", str(recording), "--estimator", "uniform",
                 "--plan-clock", "free", "--json", str(out)]) == 0
    ep, reactive = json.loads(out.read_text())["episodes"]  # (with its reactive baseline, same trial)
    assert ep["estimator"] == "uniform" and ep["mode"] == "proactive" and reactive["mode"] == "reactive"
    assert ep["n_cups_perceived"] >= 2  # so 1 / cups <= 0.5, below th_target 0.6
    assert ep["success"] and reactive["success"], ep["reason"]
    assert ep["commit_s"] is None and ep["wrong_commits"] == 0 and ep["retargets"] == 0
    # the robot starts with the confirmation, as the reactive one does: the same pick after it
    # (the two confirmations cross the channel with their own jitter)
    after = [e["completion_s"] - e["confirmation_arrived_s"] for e in (ep, reactive)]
    assert abs(after[0] - after[1]) <= 1.5 / 240, after


def test_switch_frame_must_be_positive(capsys):
    line = one_line_error(capsys, ["--proactive", "--estimator", "late-switch", "--switch-frame", "0"])
    assert "--switch-frame must be >= 1" in line
