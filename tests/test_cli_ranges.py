"""Every numeric flag of the episode, study and data CLIs (scenarios.pickup, scenarios.live,
scenarios.sweep, scenarios.report, sim.record, intent.evaluate) at both ends of its range (issue
32): the ends inside are accepted by the parser (and the config's ``validate``, where the range
is checked before any work), a value just outside is refused through ``main(argv)`` with exit 2
and one stderr line that names the flag and states its range, and nothing is written.

Fast: parsing only, no episode, no rendering (whatever would do work is swapped for a stand-in
that fails the test if a refused input reached it).
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
from pathlib import Path
from unittest import mock

import pytest

from tests.helpers import refused

REPO = Path(__file__).resolve().parents[1]
KIN_SEED = 1  # --kinematics FILE.csv: --target is a cup index of this seed's trial-0 scene

# ----------------------------------------------------------------------------- the ranges
# (flag, lowest valid, just below it, highest valid or None (unbounded), just above it, what the
# refusal says of the range); the values are argv text, given as FLAG=VALUE (argparse takes
# "-1e-9" after a space for a flag). A CLI's rows, by module name.
PICKUP_SETTINGS = [  # scenarios.pickup's settings (scenarios.live has them too)
    ("--trials", "1", "0", None, None, ">= 1"),
    ("--seed", "0", "-1", None, None, ">= 0"),
    ("--switch-frame", "1", "0", None, None, ">= 1"),
    ("--ien-frames", "1", "0", None, None, ">= 1"),
    ("--ien-horizon-frames", "0", "-1", None, None, "0 (unbounded) or >= 2"),
    ("--commit-frames", "1", "0", None, None, ">= 1"),
    ("--th-target", "1e-9", "0", "0.999999", "1", "in (0, 1)"),
    ("--latency-ms", "0", "-1e-9", None, None, ">= 0"),
    ("--jitter-ms", "0", "-1e-9", None, None, ">= 0"),
    ("--max-episode-s", "1e-9", "0", None, None, "> 0"),
    *(GAZE := [  # the eye tracker's (sim.gaze.TRACKER_RANGES): sim.record's and, as lists, the sweep's too
    ("--gaze-accuracy-deg", "0", "-1e-9", None, None, ">= 0"),
    ("--gaze-lead-s", "0", "-1e-9", None, None, ">= 0"),
    ("--gaze-lookahead-rate", "0", "-1e-9", "1", "1.000001", "in [0, 1]"),
    ]),
]
RANGES = {
    "scenarios.pickup": PICKUP_SETTINGS,
    "scenarios.live": [
        *[row for row in PICKUP_SETTINGS if row[0] != "--trials"],
        ("--trials", "1", "0", None, None, ">= 1"),  # (live's own: None, every recording or until stopped)
        ("--port", "0", "-1", "65535", "65536", "in 0..65535"),
        ("--view-fps", "1e-9", "0", None, None, "> 0"),
        ("--linger-s", "0", "-1e-9", "86400", "86400.001", "in [0, 86400]"),
        ("--gaze-min-confidence", "0", "-1e-9", "1", "1.000001", "in [0, 1]"),  # (these two need --gaze: base_argv)
        ("--gaze-offset-s", "-1e9", None, "1e9", None, "finite"),
    ],
    "scenarios.sweep": [
        ("--latency-ms", "0", "-1e-9", None, None, ">= 0"),
        ("--jitter-ms", "0", "-1e-9", None, None, ">= 0"),
        ("--th-target", "1e-9", "0", "0.999999", "1", "(0, 1)"),
        ("--trials", "1", "0", None, None, ">= 1"),
        ("--seed", "0", "-1", None, None, ">= 0"),
        ("--workers", "1", "0", None, None, ">= 1"),
        *GAZE,
    ],
    "scenarios.report": [],  # (paths and --json only)
    "sim.record": [
        ("--trials", "1", "0", None, None, ">= 1"),
        ("--seed", "0", "-1", None, None, ">= 0"),
        ("--user-seed", "0", "-1", None, None, ">= 0"),
        ("--workers", "1", "0", None, None, ">= 1"),
        ("--frames", "1", "0", None, None, ">= 1"),
        ("--fps", "1e-9", "0", None, None, "> 0"),
        ("--target", "0", "-1", "{last_cup}", "{cups}", "(0..{last_cup})"),  # --kinematics FILE.csv
        ("--cups", "2", "1", "3", "4", "2, 3 or 2-3"),  # (numbers in a string flag)
        ("--hand-size", "16x12", "12x9", "640x480", "644x483", "16..640 x 12..480"),
        *GAZE,
    ],
    "intent.evaluate": [
        ("--threads", "1", "0", "1024", "1025", "in 1..1024"),
        ("--adapt-first", "0", "-1", None, None, ">= 0"),
    ],
}
# values inside a range's hull but outside it, or not finite: refused as the ends are
EXTRA_REFUSED = [
    ("scenarios.pickup", "--ien-horizon-frames", "1", "0 (unbounded) or >= 2"),
    ("scenarios.live", "--ien-horizon-frames", "1", "0 (unbounded) or >= 2"),
    ("scenarios.pickup", "--latency-ms", "nan", ">= 0"),
    ("scenarios.pickup", "--jitter-ms", "inf", ">= 0"),
    ("scenarios.pickup", "--max-episode-s", "inf", "> 0"),
    ("scenarios.pickup", "--th-target", "nan", "(0, 1)"),
    ("scenarios.live", "--port", "99999", "in 0..65535"),
    ("scenarios.live", "--linger-s", "1e20", "in [0, 86400]"),
    ("scenarios.live", "--gaze-offset-s", "nan", "finite number"),
    ("scenarios.live", "--gaze-offset-s", "-inf", "finite number"),
    ("scenarios.sweep", "--th-target", "nan", "(0, 1)"),
    ("sim.record", "--fps", "inf", "> 0"),
]
EXTRA_ACCEPTED = [("scenarios.pickup", "--ien-horizon-frames", "2"), ("scenarios.live", "--ien-horizon-frames", "2")]


def _cases(kind: str):
    for module, rows in RANGES.items():
        for flag, low, below, high, above, says in rows:
            if kind == "accepted":
                yield from (pytest.param(module, flag, v, id=f"{module} {flag} {v}") for v in (low, high) if v)
            else:
                yield from (pytest.param(module, flag, v, says, id=f"{module} {flag} {v}") for v in (below, above) if v)
    if kind == "accepted":
        yield from (pytest.param(m, f, v, id=f"{m} {f} {v}") for m, f, v in EXTRA_ACCEPTED)
    else:
        yield from (pytest.param(m, f, v, says, id=f"{m} {f} {v}") for m, f, v, says in EXTRA_REFUSED)


# ----------------------------------------------------------------------------- each CLI's argv and its parse
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ranges")
    csv = d / "reach.csv"
    csv.write_text("t_s,x_m,y_m,z_m,aperture_m\n0,0,0,0,0.05\n0.5,0.1,0.05,0.1,0.08\n1.0,0.2,0.1,0.2,0.06\n")
    from sim.trial_maker import RecordConfig, trial_balance

    cups = trial_balance(RecordConfig(out=d / "k.npz", seed=KIN_SEED), KIN_SEED, 0)[0]
    (d / "data").mkdir()
    return {"dir": d, "csv": csv, "cups": cups}


def _fill(text: str, files) -> str:
    return text.format(cups=files["cups"], last_cup=files["cups"] - 1)


def base_argv(module: str, flag: str, files) -> tuple[list[str], list[Path]]:
    """Argv that is good but for ``flag`` (added after it), and the outputs it names (never written)."""
    d = files["dir"]
    if module == "scenarios.pickup":
        return ["--proactive", "--json", str(d / "p.json")], [d / "p.json"]
    if module == "scenarios.live":
        gaze = ["--gaze", str(d / "gaze.csv")] if flag.startswith("--gaze-") else []  # (read by the run, not the parse)
        return ["--source", str(d / "none.npz"), "--no-server", *gaze, "--json", str(d / "l.json")], [d / "l.json"]
    if module == "scenarios.sweep":
        return ["--out", str(d / "sweep")], [d / "sweep"]
    if module == "sim.record":
        if flag == "--target":
            return ["--seed", str(KIN_SEED), "--out", str(d / "k.npz"), "--kinematics", str(files["csv"])], [d / "k.npz"]
        seed = [] if flag == "--seed" else ["--seed", "1"]
        trials = [] if flag == "--trials" else ["--trials", "2"]
        return [*trials, *seed, "--out", str(d / "dataset")], [d / "dataset"]
    if module == "intent.evaluate":
        return (["--data", str(d / "data"), "--checkpoint", str(REPO / "checkpoints" / "depth-ao"),
                 "--json", str(d / "e.json")], [d / "e.json"])
    raise AssertionError(module)


def parse(module: str, argv: list[str]):
    """The parse step of ``module``'s CLI and the checks its run makes before any work."""
    mod = importlib.import_module(module)
    parsed = mod.parse_args(argv)
    if module == "scenarios.live":
        parsed[0].validate()
    elif module in ("scenarios.pickup", "scenarios.sweep"):
        parsed.validate()
    return parsed


@pytest.fixture()
def no_work(monkeypatch):
    """What would do work, swapped for stand-ins that fail: the refused input must stop before it."""
    def reached(*args, **kwargs):
        raise AssertionError("out-of-range input reached the work")

    from intent import evaluate
    from scenarios import live, pickup
    from sim import record

    for mod, name in ((pickup, "load_models"), (pickup, "load_trials"), (live, "load_models"), (live, "parse_source"),
                      (live, "bind"), (record, "TrialMaker"), (record, "record_dataset"),
                      (evaluate, "load_affordance_net"), (evaluate, "evaluate_ien_checkpoints")):
        monkeypatch.setattr(mod, name, reached)
    from scenarios.sweep_runner import EpisodeFunctions

    return EpisodeFunctions(reached, reached, reached)


def main_of(module: str, fns):
    mod = importlib.import_module(module)
    if module == "scenarios.sweep":
        return lambda argv: mod.main(argv, fns)
    return mod.main


# ----------------------------------------------------------------------------- the tests
@pytest.mark.parametrize("module,flag,value", _cases("accepted"))
def test_the_ends_of_the_range_are_accepted(module, flag, value, files):
    argv, outputs = base_argv(module, flag, files)
    value = _fill(value, files)
    parsed = parse(module, [*argv, f"{flag}={value}"])
    assert parsed is not None
    assert not any(p.exists() for p in outputs)


@pytest.mark.parametrize("module,flag,value,says", _cases("refused"))
def test_a_value_out_of_range_is_one_line_naming_the_flag_and_range(module, flag, value, says, files, capfd, no_work):
    argv, outputs = base_argv(module, flag, files)
    value, says = _fill(value, files), _fill(says, files)
    line = refused(main_of(module, no_work), [*argv, f"{flag}={value}"], capfd, module, flag, says)
    assert "Traceback" not in line
    assert not any(p.exists() for p in outputs), outputs


class _Parsed(Exception):
    pass


def parser_of(module: str) -> argparse.ArgumentParser:
    """The parser ``module``'s CLI builds (caught at its first parse)."""
    mod = importlib.import_module(module)

    def capture(self, *args, **kwargs):
        raise _Parsed(self)

    with mock.patch.object(argparse.ArgumentParser, "parse_known_args", capture):
        try:
            (getattr(mod, "parse_args", None) or mod.main)([])
        except _Parsed as parsed:
            return parsed.args[0]
    raise AssertionError(f"{module} parsed nothing")


def takes_a_number(action: argparse.Action) -> bool:
    if action.type in (int, float):
        return True
    if action.type is None or not callable(action.type):
        return False
    for text in ("1", "0.5", "2", "100"):
        try:
            value = action.type(text)
        except (argparse.ArgumentTypeError, TypeError, ValueError):
            continue
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return False


@pytest.mark.parametrize("module", list(RANGES))
def test_every_numeric_flag_is_in_the_table(module):
    numeric = {action.option_strings[-1] for action in parser_of(module)._actions
               if action.option_strings and takes_a_number(action)}
    tabled = {row[0] for row in RANGES[module]}
    assert numeric <= tabled, f"{module}: numeric flags without a range test: {sorted(numeric - tabled)}"


def test_python_dash_m_live_port_99999_is_one_line(tmp_path):
    """The entry point itself: once a traceback (OverflowError: bind(): port must be 0-65535)."""
    out = tmp_path / "l.json"
    r = subprocess.run([sys.executable, "-m", "scenarios.live", "--source", str(tmp_path / "none.npz"),
                        "--port", "99999", "--json", str(out)], cwd=REPO, capture_output=True, text=True, timeout=120)
    lines = [line for line in r.stderr.splitlines() if line.strip() and "pybullet build time" not in line]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0] == "python -m scenarios.live: error: argument --port: must be in 0..65535, got 99999", lines[0]
    assert not out.exists()
