"""The gaze estimators (intent.gaze, intent.gaze_fusion): gaze names a target fixated before the
reach, a lost tracker leaves gaze-fusion exactly the hand estimator, a look-ahead on a distractor
does not commit gaze-fusion against the hand, no sample from after a frame's time reaches it, and
a malformed gaze-fusion folder is refused in one line."""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from intent.estimators import DEFAULT_GAZE_FUSION, EstimatorError, make_estimator
from intent.evaluate_estimator import perception_of, run_trial
from intent.gaze import GazeEstimator, gaze_for_frame
from intent.gaze_fusion import GazeFusionEstimator, load_gaze_fusion_config
from sim.gaze import reach_onset_s
from sim.recording import GazeTrack
from sim.trial_maker import RecordConfig, TrialMaker

FRAMES = 15
TH_TARGET = 0.6
# a user who fixates the target 0.5 s before reach onset and makes no look-ahead (the tracker: the user's own)
LEADS_BY_HALF_A_SECOND = {"target_lead_s": 0.5, "lead_sd_s": 0.0, "lookahead_rate": 0.0}


@pytest.fixture(scope="module")
def maker():
    m = TrialMaker(RecordConfig(out=Path("unused"), trials=1, frames=FRAMES, user_seed=7))
    try:
        yield m
    finally:
        m.close()


def make(maker, index: int, **settings) -> dict:
    maker.gaze_settings = settings
    trial = maker.make(3, index)
    trial["name"] = f"trial {index}"
    return trial


class SureHand:
    """A hand estimator that gives cup ``cup`` probability ``p`` on every frame, the rest shared."""

    def __init__(self, cup: int, p: float = 0.8):
        self.cup, self.p = cup, p

    def reset(self, perception) -> None:
        n = len(perception.perceived)
        self.probs = np.zeros(perception.n_cups)
        self.probs[perception.perceived] = (1 - self.p) / max(n - 1, 1)
        self.probs[self.cup] = self.p

    def step(self, frame):
        return self.probs.copy()


def run(estimator, trial):
    return run_trial(estimator, trial, trial["affordance"], trial["cup_bboxes_px"], 0, FRAMES)


@pytest.mark.parametrize("index", range(4))
def test_gaze_names_a_target_fixated_half_a_second_ahead_before_the_reach_starts(maker, index):
    trial = make(maker, index, **LEADS_BY_HALF_A_SECOND)
    kin = {"t_s": trial["t_s"], "grip_center_m": trial["grip_center_m"]}
    assert trial["t_s"][0] < reach_onset_s(kin)  # frame 1 comes before the hand has moved 5 mm
    p = run(GazeEstimator(), trial)[0]  # after frame 1
    assert int(np.argmax(p)) == trial["target_index"] and p[trial["target_index"]] > TH_TARGET


def test_a_user_whose_gaze_drops_out_gets_exactly_the_hand_estimators_probabilities(maker, capsys):
    trial = make(maker, 0, dropout_rate=1.0)
    assert not trial["gaze"].valid.any()
    hand = run(make_estimator("fusion"), trial)
    fused = make_estimator("gaze-fusion")
    assert np.array_equal(run(fused, trial), hand)
    assert np.array_equal(run(fused, {**trial, "gaze": None}), hand)  # a recording without gaze
    said = [line for line in capsys.readouterr().err.splitlines() if "gaze-fusion" in line]
    assert len(said) == 1 and "hand estimator (fusion) alone" in said[0]
    assert fused.reaches_without_gaze == 2


def looking_at(trial: dict, cup: int, t_from_s: float, t_to_s: float, rate_hz: float = 120.0) -> GazeTrack:
    """A tracker's samples on the centre of ``cup``'s box from ``t_from_s`` to ``t_to_s``."""
    x0, y0, x1, y1 = trial["cup_bboxes_px"][cup]
    t = np.arange(t_from_s, t_to_s, 1 / rate_hz)
    return GazeTrack(t, np.tile([(x0 + x1) / 2, (y0 + y1) / 2], (len(t), 1)), np.ones(len(t), bool))


def joined(*tracks: GazeTrack) -> GazeTrack:
    return GazeTrack(np.concatenate([g.t_s for g in tracks]), np.concatenate([g.px for g in tracks]),
                     np.concatenate([g.valid for g in tracks]))


def test_a_look_ahead_on_a_distractor_does_not_commit_gaze_fusion_against_the_hand(maker):
    """The target held from 0.5 s before frame 1, then a look-ahead of 0.45 s (the prior's longest
    fixation) on a distractor during frames 1..14, then the target again; the hand gives the target 0.8."""
    trial = make(maker, 1)
    target = int(trial["target_index"])
    distractor = next(i for i in range(len(trial["cup_bboxes_px"])) if i != target)
    trial["gaze"] = joined(looking_at(trial, target, -0.5, 0.0), looking_at(trial, distractor, 0.0, 0.45),
                           looking_at(trial, target, 0.45, 0.5))
    shipped = load_gaze_fusion_config(DEFAULT_GAZE_FUSION)
    gaze = run(GazeEstimator(shipped.gaze_filter), trial)
    assert gaze[-2, distractor] > gaze[0, distractor] + 0.3  # the look-ahead moves the gaze filter a long way
    fused = run(GazeFusionEstimator(SureHand(target, 0.8), shipped), trial)
    assert (fused[:, distractor] <= TH_TARGET).all()  # with the hand naming the target: no commit to the distractor
    uninformed = run(GazeFusionEstimator(SureHand(target, 1 / len(trial["cup_bboxes_px"])), shipped), trial)
    assert uninformed[-2, distractor] > fused[-2, distractor]  # (the hand is what holds it back)


def test_a_long_enough_fixation_on_the_distractor_wins_over_the_hand(maker):
    """Gaze-fusion is not the hand: the distractor fixated from 0.5 s before frame 1 on is named
    although the hand gives the target 0.6."""
    trial = make(maker, 1)
    target = int(trial["target_index"])
    distractor = next(i for i in range(len(trial["cup_bboxes_px"])) if i != target)
    trial["gaze"] = looking_at(trial, distractor, -0.5, 0.5)
    fused = run(GazeFusionEstimator(SureHand(target, 0.6), load_gaze_fusion_config(DEFAULT_GAZE_FUSION)), trial)
    assert fused[-1, distractor] > TH_TARGET


def test_no_sample_from_after_a_frames_time_reaches_the_estimator(maker):
    trial = make(maker, 2)
    track, t_frames = trial["gaze"], trial["t_s"]
    got = [gaze_for_frame(track, t_frames, k) for k in range(len(t_frames))]
    for k, g in enumerate(got):
        assert (g.t_s <= t_frames[k]).all() and (k == 0 or (g.t_s > t_frames[k - 1]).all())
    joined = np.concatenate([g.t_s for g in got])
    np.testing.assert_array_equal(joined, track.t_s[track.t_s <= t_frames[-1]])  # each sample once, in order
    assert gaze_for_frame(None, t_frames, 0) is None


def test_gaze_is_deterministic(maker):
    trial = make(maker, 3)
    np.testing.assert_array_equal(run(GazeEstimator(), trial), run(GazeEstimator(), trial))


def test_the_episode_hands_an_estimator_the_gaze_of_its_frame_only(maker):
    from scenarios.episode import estimate

    trial = make(maker, 0)

    class Watch(SureHand):
        reads_gaze = True
        seen: list = []

        def step(self, frame, gaze=None):
            self.seen.append(gaze)
            return super().step(frame)

    est = Watch(int(trial["target_index"]))
    est.reset(perception_of(trial, trial["affordance"], trial["cup_bboxes_px"], 0))
    for k in range(3):
        estimate(est, trial["hand_depth_mm"][k], len(trial["cup_bboxes_px"]), None, k, trial)
    assert all(g.t_s.max() <= trial["t_s"][k] for k, g in enumerate(est.seen))
    assert est.seen[1].t_s.min() > trial["t_s"][0]


@pytest.mark.parametrize("config, problem", [
    ("not json", "not valid JSON"),
    ({"model_type": "teleop-intent/fusion"}, "is not a gaze-fusion config"),
    ({"hand_estimator": "fusion", "hand_checkpoint": "checkpoints/fusion", "hand_weight": 1.0}, "missing 'gaze_weight'"),
    ({"hand_estimator": "fusion", "hand_checkpoint": "checkpoints/fusion", "hand_weight": 1.0, "gaze_weight": -1},
     "gaze_weight must be a finite number >= 0"),
    ({"hand_estimator": "gaze", "hand_checkpoint": "x", "hand_weight": 1.0, "gaze_weight": 1.0}, "hand_estimator 'gaze'"),
    ({"hand_estimator": "fusion", "hand_checkpoint": "checkpoints/fusion", "hand_weight": 1.0, "gaze_weight": 1.0,
      "gaze_filter": {"lapse": 2.0}}, "lapse must be at most 1"),
    ({"hand_estimator": "fusion", "hand_checkpoint": "checkpoints/fusion", "hand_weight": 1.0, "gaze_weight": 1.0,
      "gaze_filter": {"speed": 1}}, "unknown gaze filter settings ['speed']"),
])
def test_a_malformed_gaze_fusion_folder_is_refused_in_one_line(tmp_path, config, problem):
    folder = tmp_path / "gf"
    folder.mkdir()
    text = config if isinstance(config, str) else json.dumps({"model_type": "teleop-intent/gaze-fusion", **config})
    (folder / "config.json").write_text(text)
    with pytest.raises(EstimatorError) as e:
        make_estimator("gaze-fusion", motion_checkpoint=folder)
    assert problem in str(e.value) and str(folder) in str(e.value) and "\n" not in str(e.value)


def test_evaluate_refuses_a_malformed_gaze_fusion_folder_in_one_line(tmp_path, capsys, monkeypatch):
    from intent import evaluate

    (tmp_path / "config.json").write_text('{"model_type": "teleop-intent/gaze-fusion", "hand_weight": [1]}')
    monkeypatch.setattr(sys, "argv", ["x"])
    with pytest.raises(SystemExit) as e:
        evaluate.main(["--estimator", "gaze-fusion", "--motion-checkpoint", str(tmp_path), "--data", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "gaze-fusion config" in err


def test_the_shipped_gaze_fusion_was_selected_on_simulated_users_only():
    raw = json.loads((DEFAULT_GAZE_FUSION / "config.json").read_text())
    assert raw["data"]["config"]["population"] is True and raw["data"]["config"]["user_seed"] is None
    assert raw["command"].startswith("python -m intent.gaze_calibrate")
    assert dataclasses.asdict(load_gaze_fusion_config(DEFAULT_GAZE_FUSION))["hand_estimator"] == "fusion"
