"""The intent tests' synthetic trial folder (tests.helpers.write_trials)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import write_trials


@pytest.fixture(scope="session")
def trial_dir(tmp_path_factory) -> Path:
    return write_trials(tmp_path_factory.mktemp("ien_trials"), 6, n_frames=16)
