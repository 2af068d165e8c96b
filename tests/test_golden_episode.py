"""The pickup CLI decides as it did: its JSON on one fixed fresh trial in every mode against the
reference in tests/data/golden_episode.json (tests/golden.py: what it keeps, how to regenerate
it on purpose)."""

import copy
import json

import pytest

from tests import golden


def _reference(clock: str = "free") -> dict:  # (the comparator's own tests use the paused clock's)
    return json.loads(golden.REFERENCES[clock].read_text())


@pytest.mark.determinism  # (.ci/run runs these again on one busy core, another hash seed)
@pytest.mark.slow  # four full pickup episodes (about a minute)
@pytest.mark.parametrize("clock", ["charged", "free"])
def test_pickup_json_matches_the_golden_episodes(tmp_path, clock):
    """On the charged clock, and on the paused one (``free``: the reference of every study before
    the charged clock, its decisions and numbers unchanged, the clock's fields added)."""
    result = golden.run_pickup(tmp_path / "golden.json", clock)
    diff = golden.differences(_reference(clock), golden.decisions_of(result, golden.REPO))
    assert not diff, "the pickup episodes changed (regenerate only on purpose: python -m tests.golden " \
                     f"--write --clock {clock}):\n" + "\n".join(diff[:40])


@pytest.mark.parametrize("clock", ["charged", "free"])
def test_reference_covers_every_mode_and_a_retarget(clock):
    ref = _reference(clock)
    assert [e["mode"] for e in ref["episodes"]] == ["reactive", "proactive", "oracle", "hedge"]
    assert all(e["success"] for e in ref["episodes"])
    assert any(e["retargets"] > 0 for e in ref["episodes"])
    assert not any("wall" in k for e in ref["episodes"] for k in e)


@pytest.mark.parametrize("path, value", [
    (("episodes", 1, "commit_frame"), 3),                      # a decision
    (("episodes", 2, "completion_s"), 4.0167),                 # a number of the timeline
    (("episodes", 3, "control", "grasp_way", "hook"), "side"),  # deep inside
    (("episodes", 0, "safety", "collisions"), 1),
    (("episodes", 1, "path_length_m"), None),                  # a type
    (("modes", "proactive", "oracle_share"), 0.88560),          # a share moved past its 1e-6
    (("config", "th_target"), 0.7),                            # a setting
])
def test_a_changed_decision_is_caught(path, value):
    ref = _reference()
    new = copy.deepcopy(ref)
    node = new
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    diff = golden.differences(ref, new)
    assert len(diff) == 1 and diff[0].startswith("." + path[0]), diff


def test_a_missing_or_added_field_is_caught_and_wall_clock_is_not():
    ref = _reference()
    new = copy.deepcopy(ref)
    del new["episodes"][0]["commit_s"]
    new["episodes"][1]["extra"] = 1
    assert len(golden.differences(ref, new)) == 2
    timed = copy.deepcopy(ref)
    timed["episodes"][0]["wall_s"] = 3.0
    timed["episodes"][0]["control"]["plan_wall_s"] = 1.0
    assert golden.differences(ref, golden.without_wall(timed)) == []
    tiny = copy.deepcopy(ref)
    tiny["episodes"][1]["completion_s"] *= 1 + 1e-12
    assert golden.differences(ref, tiny) == []


@pytest.mark.parametrize("path, moved_by, caught", [
    (("episodes", 2, "completion_s"), golden.PHYSICS_STEP_S, True),   # one physics step later
    (("episodes", 2, "completion_s"), golden.PHYSICS_STEP_S / 10, False),
    (("modes", "oracle", "completion_s", "mean"), golden.PHYSICS_STEP_S, True),       # the summary's times are times too
    (("episodes", 1, "safety", "min_table_clearance_m"), 2e-6, True),  # a clearance by 2 micrometres
    (("episodes", 1, "safety", "min_table_clearance_m"), 1e-8, False),
    (("episodes", 1, "control", "grasp_way", "grasp_position_m", 0), 2e-3, True),  # the grasp by 2 mm
    (("episodes", 1, "control", "grasp_way", "grasp_position_m", 0), 1e-4, False),  # by a library's rounding
    (("episodes", 0, "hand_path_m"), 2e-3, True),
])
def test_each_kind_of_number_is_compared_at_its_stated_precision(path, moved_by, caught):
    ref = _reference()
    new = copy.deepcopy(ref)
    node = new
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] += moved_by
    assert bool(golden.differences(ref, new)) is caught


def test_the_tolerances_are_stated_with_their_reasons():
    kinds = [golden.TIMES, golden.PERCEIVED_POSE, golden.GEOMETRY, golden.OTHER]
    assert all(k.why and (k.abs_tol > 0 or k.rel_tol > 0) for k in kinds)
    assert golden.tolerance_for("completion_s") is golden.TIMES
    assert golden.tolerance_for("approach_dir") is golden.PERCEIVED_POSE
    assert golden.tolerance_for("max_tracking_error_rad") is golden.GEOMETRY
    assert golden.tolerance_for("oracle_share") is golden.OTHER
