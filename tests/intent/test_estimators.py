from pathlib import Path

import numpy as np
import pytest

from intent.estimators import (
    BUILTIN,
    EstimatorError,
    IENEstimator,
    LateSwitch,
    Perception,
    check_probabilities,
    make_estimator,
)
from intent.streaming import StreamingEstimator
from tests.helpers import make_trial

REPO = Path(__file__).resolve().parents[2]
FRAME = np.zeros((60, 80), np.uint16)


def perception(positions, base=(0.0, 0.0), target=None, seed=(0, 0)) -> Perception:
    """Cups at the given xy (None: a box the robot has no position for)."""
    boxes = np.array([[10 * i, 10, 10 * i + 8, 20] for i in range(len(positions))])
    pos = tuple(None if p is None else np.array([*p, 0.75]) for p in positions)
    return Perception(np.zeros((120, 160), np.uint8), boxes, pos, np.array(base), seed, target)


def run(est, p: Perception, n_frames: int = 3) -> list[np.ndarray]:
    est.reset(p)
    return [check_probabilities(est.step(FRAME), p.n_cups) for _ in range(n_frames)]


def test_nearest_is_the_cup_nearest_the_base():
    p = perception([(1.0, 0.5), (0.6, -0.1), (0.7, 0.3)], base=(0.1, 0.0))
    for probs in run(make_estimator("nearest"), p):
        np.testing.assert_array_equal(probs, [0, 1, 0])
    far_base = perception([(1.0, 0.5), (0.6, -0.1), (0.7, 0.3)], base=(1.0, 0.8))
    np.testing.assert_array_equal(run(make_estimator("nearest"), far_base)[0], [1, 0, 0])


def test_nearest_skips_unseen_cups():
    p = perception([None, (0.6, 0.0)], base=(0.0, 0.0))
    np.testing.assert_array_equal(run(make_estimator("nearest"), p)[0], [0, 1])


def test_uniform_is_equal_over_the_perceived_cups_and_never_above_half():
    p = perception([(0.6, 0.0), None, (0.7, 0.3)])
    for probs in run(make_estimator("uniform"), p):
        np.testing.assert_array_equal(probs, [0.5, 0, 0.5])
    probs = run(make_estimator("uniform"), perception([(0.6, 0.0)] * 3))[0]
    np.testing.assert_allclose(probs, [1 / 3] * 3)


def test_random_is_one_perceived_cup_held_and_seeded_by_the_episode():
    positions = [(0.5 + 0.1 * i, 0.0) for i in range(4)] + [None]
    choices = []
    for trial in range(40):
        frames = run(make_estimator("random"), perception(positions, seed=(7, trial)), n_frames=4)
        for probs in frames:
            np.testing.assert_array_equal(probs, frames[0])  # held from the first frame
        assert frames[0].sum() == 1.0 and frames[0].max() == 1.0
        choices.append(int(np.argmax(frames[0])))
    assert 4 not in choices  # never the unseen cup
    assert set(choices) == {0, 1, 2, 3}  # uniform over the perceived ones (40 draws)
    again = [int(np.argmax(run(make_estimator("random"), perception(positions, seed=(7, t)))[0])) for t in range(40)]
    assert again == choices
    other_seed = [int(np.argmax(run(make_estimator("random"), perception(positions, seed=(8, t)))[0]))
                  for t in range(40)]
    assert other_seed != choices


def test_wrong_until_confirm_names_a_wrong_cup_firmly_on_every_frame():
    p = perception([(0.6, 0.0), (0.6, 0.1), (0.6, 0.4)], target=0)
    for probs in run(make_estimator("wrong-until-confirm"), p, n_frames=60):
        np.testing.assert_array_equal(probs, [0, 0, 1])  # the cup farthest from the target
    only_target = perception([(0.6, 0.0)], target=0)
    np.testing.assert_array_equal(run(make_estimator("wrong-until-confirm"), only_target)[0], [0])


def test_late_switch_turns_to_the_target_at_the_switch_frame():
    p = perception([(0.6, 0.0), (0.6, 0.4), (0.6, 0.1)], target=2)
    frames = run(make_estimator("late-switch", switch_frame=5), p, n_frames=8)
    for k, probs in enumerate(frames, start=1):
        np.testing.assert_array_equal(probs, [0, 0, 1] if k >= 5 else [0, 1, 0], err_msg=f"frame {k}")
    assert LateSwitch().switch_frame == 40
    with pytest.raises(EstimatorError, match="switch frame"):
        LateSwitch(0)


@pytest.mark.parametrize("name", ["wrong-until-confirm", "late-switch"])
def test_told_target_estimators_need_the_target(name):
    est = make_estimator(name)
    assert est.needs_target
    with pytest.raises(EstimatorError, match="told the target"):
        est.reset(perception([(0.6, 0.0), (0.7, 0.0)], target=None))


def test_only_the_robustness_tests_are_told_the_target():
    told = {name for name, cls in BUILTIN.items() if getattr(cls, "needs_target", False)}
    assert told == {"wrong-until-confirm", "late-switch"}


@pytest.mark.parametrize("probs,needle", [
    ([0.5, 0.5], "2 probabilities"),
    ([[0.2, 0.2, 0.2]], r"shape \(1, 3\)"),
    ([0.2, np.nan, 0.2], "finite"),
    ([0.2, np.inf, 0.2], "finite"),
    ([0.7, -0.1, 0.2], "negative"),
    ([1.0, 1.0, 1.0], "summing to 3.000"),
    ("abc", "not an array"),
    (None, r"shape \(\)"),
])
def test_bad_probabilities_are_named(probs, needle):
    with pytest.raises(EstimatorError, match=needle) as info:
        check_probabilities(probs, 3)
    assert "\n" not in str(info.value)


def test_good_probabilities_pass_unchanged():
    p = np.array([0.2, 0.3, 0.4999])  # the rest is "no cup"; rounding above 1 within 1e-3 passes
    assert check_probabilities(p, 3) is p
    check_probabilities([0.5, 0.5005, 0.0], 3)
    check_probabilities(np.zeros(3), 3)
    with pytest.raises(EstimatorError):
        check_probabilities([0.5, 0.502, 0.0], 3)


@pytest.mark.parametrize("spec,needle", [
    ("no-such-estimator", "unknown estimator"),
    ("no_such_module_xyz:Estimator", "cannot import no_such_module_xyz"),
    ("tests.scenarios.bad_estimators:NoSuchClass", "has no class NoSuchClass"),
    ("tests.scenarios.bad_estimators:NeedsArguments", "NeedsArguments() failed"),
    ("tests.scenarios.bad_estimators:NoStep", "no step method"),
    ("tests.scenarios.bad_estimators:", "expected module:Class"),
    (":Class", "expected module:Class"),
])
def test_bad_estimator_names_are_one_line_errors(spec, needle):
    with pytest.raises(EstimatorError, match=needle.replace("(", r"\(").replace(")", r"\)")) as info:
        make_estimator(spec)
    assert "\n" not in str(info.value)


def test_a_user_class_loads_by_module_and_name():
    est = make_estimator("tests.scenarios.bad_estimators:WrongLength")
    assert type(est).__name__ == "WrongLength"


def test_ien_wrapper_gives_exactly_the_streaming_estimators_numbers():
    """The shipped checkpoint on a synthetic reach, with the scenario's 10-frame horizon."""
    t = make_trial(11, n_frames=16, n_cups=3)
    ckpt = REPO / "checkpoints" / "depth-ao"
    reference = StreamingEstimator.from_pretrained(ckpt, horizon_frames=10)
    reference.reset(affordance=t["affordance"], cup_bboxes_px=t["cup_bboxes_px"])
    est = make_estimator("ien", checkpoint=ckpt, horizon_frames=10)
    assert isinstance(est, IENEstimator) and est.modality == "depth" and est.last_heatmap is None
    p = Perception(t["affordance"], t["cup_bboxes_px"], (None,) * 3, np.zeros(2))
    est.reset(p)
    for k, frame in enumerate(t["hand_depth_mm"]):
        heat = reference.step(frame)
        probs = check_probabilities(est.step(frame), 3)
        np.testing.assert_array_equal(probs, reference.probabilities(heat), err_msg=f"frame {k + 1}")
        np.testing.assert_array_equal(est.last_heatmap, heat)
    assert not np.allclose(probs, 1 / 3)  # the frames did move the estimate


def test_ien_needs_a_checkpoint_and_reports_a_bad_one(tmp_path):
    with pytest.raises(EstimatorError, match="checkpoint"):
        make_estimator("ien")
    with pytest.raises((OSError, ValueError)):
        make_estimator("ien", checkpoint=tmp_path / "missing")


def test_perception_checks_one_position_per_box():
    with pytest.raises(ValueError, match="2 cup positions for 3 cup boxes"):
        Perception(np.zeros((120, 160), np.uint8), np.zeros((3, 4), int), (None, None), np.zeros(2))
