"""The scripts of examples/ run as a reader would run them (``python examples/NAME.py``), and say
what they promise."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # each runs full pickup episodes


def run(name: str, *args: str) -> str:
    out = subprocess.run([sys.executable, str(REPO / "examples" / name), *args], cwd=REPO, capture_output=True,
                         text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Traceback" not in out.stderr
    return out.stdout


def test_own_estimator_in_the_loop():
    printed = run("own_estimator.py")
    assert re.search(r"^proactive: picked cup \d in [\d.]+ s, committed at [\d.]+ s", printed, re.M), printed
    assert re.search(r"^reactive: picked cup \d in [\d.]+ s", printed, re.M), printed


def test_gymnasium_loop_with_a_hand_written_policy():
    printed = run("gym_policy.py")
    assert re.search(r"heading for cup \d", printed), printed
    assert re.search(r"^return -[\d.]+: picked, completion [\d.]+ s", printed, re.M), printed


def test_a_small_sweep_and_its_pooled_report(tmp_path):
    printed = run("sweep_and_report.py", str(tmp_path / "sweep"))
    assert "latency 100 ms: proactive saves" in printed and "latency 400 ms: proactive saves" in printed, printed
    assert "pooled 4 episodes" in printed, printed
    assert (tmp_path / "sweep" / "pooled.json").is_file() and (tmp_path / "sweep" / "summary.json").is_file()
