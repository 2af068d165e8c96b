"""scenarios.sweep --adapt: motion and fusion cells become one operator's session each."""

from __future__ import annotations

from pathlib import Path

from scenarios.sweep import parse_args
from scenarios.sweep_config import SweepConfig
from scenarios.sweep_runner import is_session, sessions


def test_adapt_makes_motion_cells_sessions_and_passes_the_flag(tmp_path):
    cfg = parse_args(["--out", str(tmp_path / "s"), "--estimator", "motion", "ien", "--adapt", "--trials", "3"])
    assert cfg.adapt and cfg.grid()["adapt"] is True
    units = sessions(cfg.jobs(3), cfg.learning())
    motion = [u for u in units if u[0].cell.estimator == "motion"]
    ien = [u for u in units if u[0].cell.estimator == "ien"]
    assert len(motion) == 1 and len(motion[0]) == 3 * len(cfg.modes) and is_session(motion[0], cfg.learning())
    assert all(len(u) == 1 and not is_session(u, cfg.learning()) for u in ien)
    by_estimator = {c.estimator: cfg.pickup_config(c) for c in cfg.cells()}
    assert by_estimator["motion"].estimator.adapt and not by_estimator["ien"].estimator.adapt
    by_estimator["motion"].validate()


def test_without_adapt_nothing_changes():
    cfg = SweepConfig(out=Path("unused"), estimator=["motion"])
    assert "adapt" not in cfg.grid()
    assert all(len(u) == 1 for u in sessions(cfg.jobs(2), cfg.learning()))
    assert not cfg.pickup_config(cfg.cells()[0]).estimator.adapt
