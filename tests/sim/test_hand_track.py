"""The hand track from the D435 depth stream (sim.hand_track) against the recorded grip path."""

from __future__ import annotations

import numpy as np
import pytest

from sim.hand_camera import HandCameraConfig
from sim.hand_track import HandTracker, grip_path_camera_m, intrinsics_for, track_depth
from sim.record import record_dataset
from sim.recording import load_trial
from sim.trial_maker import RecordConfig

# The bound the benchmark's figures support (benchmarks/bench_motion.py, docs/intent.md): over the
# first 15 frames the tracked hand's displacement since frame 1 is within 30 mm of the grip's in
# the median frame; the hand point itself sits a few cm from the grip (it is the hand's centroid).
DISPLACEMENT_BOUND_M = 0.030


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("track")
    record_dataset(RecordConfig(out=out, seed=31, trials=3, user_seed=91), progress=False)
    return [load_trial(p) for p in sorted(out.glob("trial_*.npz"))]


def test_intrinsics_agree_with_the_hand_camera():
    for w, h in ((80, 60), (160, 120), (640, 480)):
        assert np.array_equal(intrinsics_for(w, h), HandCameraConfig(width=w, height=h).intrinsics)


def test_track_follows_the_recorded_grip_path(recorded):
    errors = []
    for trial in recorded:
        track = track_depth(trial["hand_depth_mm"][:15])
        assert track["valid"].all()
        grip = grip_path_camera_m(trial)[:15]
        hand = track["hand_m"]
        errors += list(np.linalg.norm((hand - hand[0]) - (grip - grip[0]), axis=1)[1:])
        # the track moves with the hand: from frame 1 to 15 it travels with the grip, not elsewhere
        moved_grip, moved_hand = grip[-1] - grip[0], hand[-1] - hand[0]
        assert np.dot(moved_grip, moved_hand) / (np.linalg.norm(moved_grip) * np.linalg.norm(moved_hand)) > 0.8
    assert np.median(errors) < DISPLACEMENT_BOUND_M


def test_a_frame_without_a_hand_is_invalid_not_a_guess(recorded):
    depth = recorded[0]["hand_depth_mm"][0].copy()
    tracker = HandTracker(intrinsics_for(80, 60))
    tracker.step(depth)
    empty = np.where(depth > 0, np.uint16(3000), np.uint16(0))  # everything far: no arm above the desk
    tracker.plane = (np.array([0.0, 0.0, -1.0]), 5.0)
    obs = tracker.step(empty)
    assert not obs.valid and np.all(np.isnan(obs.hand_m))


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="uint16"):
        track_depth(np.zeros((2, 60, 80), np.float32))
