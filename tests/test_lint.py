import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    r = subprocess.run([ruff, "check", "."], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_no_pickle_loading():
    for path in REPO.glob("*/**/*.py"):
        if "tests" in path.parts:
            continue
        text = path.read_text()
        assert "allow_pickle=True" not in text, path
        assert "pickle.load" not in text, path
        assert "torch.load(" not in text or "weights_only=True" in text, path


def test_import_packages():
    r = subprocess.run([sys.executable, "-c", "import sim, intent, control, scenarios"], cwd=REPO,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
