"""The motion estimator (intent.motion), its adaptation (intent.motion_adapt) and the fusion."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from intent.estimators import EstimatorError, check_probabilities, make_estimator
from intent.fusion import fuse
from intent.motion import HMDGeometry, MotionGoalModel, MotionModelConfig, goal_posterior
from intent.motion_adapt import MotionAdaptationError, MotionAdapter

CUPS_ROBOT_CAMERA_M = np.array([[-0.18, 0.25, 0.75], [0.0, 0.25, 0.8], [0.18, 0.25, 0.75]])
START_M = np.array([0.12, 0.20, 0.40])  # the rest point in the D435 frame (about where the hand rests)


def synthetic_reach(goal: np.ndarray, bow: float, angle: float, up: np.ndarray, n: int = 30,
                    noise_m: float = 0.0, rng=None) -> np.ndarray:
    """A reach from START_M to ``goal`` with the path model's bow (or a straight one, bow 0)."""
    cfg = MotionModelConfig(bows=(bow,), bow_prior=(1.0,), bow_angles_rad=(angle,), gains=(1.0,), path_samples=n)
    path = MotionGoalModel(cfg, goal[None, None], START_M, up).paths[0, 0, 0, 0]
    if noise_m:
        path = path + rng.normal(0, noise_m, path.shape)
    return path


def posterior_along(model: MotionGoalModel, path: np.ndarray, log_prior: np.ndarray) -> list[np.ndarray]:
    evidence, out = np.zeros(model.paths.shape[:4]), []
    for p in path:
        evidence += model.frame_log_likelihood(p)
        out.append(goal_posterior(evidence, log_prior, model.valid))
    return out


def test_a_straight_reach_is_named_before_its_midpoint():
    geo, cfg = HMDGeometry(), MotionModelConfig()
    goals = geo.goals(CUPS_ROBOT_CAMERA_M, cfg.gains)
    for target in range(3):
        path = synthetic_reach(goals[1, target], 0.0, 0.0, geo.up)
        probs = posterior_along(MotionGoalModel(cfg, goals, START_M, geo.up), path, np.log(cfg.prior()))
        named = [k for k, p in enumerate(probs) if p.argmax() == target and p.max() > 0.6]
        assert named and named[0] < len(path) // 2, (target, [p.round(2) for p in probs])
        for p in probs:
            check_probabilities(p, 3)


def early_accuracy(adapter: MotionAdapter, reaches, goals, geo, frame: int) -> float:
    hits = 0
    for target, path in reaches:
        model = MotionGoalModel(adapter.config, goals, START_M, geo.up)
        hits += posterior_along(model, path[:frame], adapter.log_prior())[-1].argmax() == target
    return hits / len(reaches)


def test_adaptation_to_a_strongly_bowed_user_lifts_early_accuracy():
    geo, cfg = HMDGeometry(), MotionModelConfig()
    goals = geo.goals(CUPS_ROBOT_CAMERA_M, cfg.gains)
    rng = np.random.default_rng(3)

    def reaches(n):  # this user bows strongly and to one side, every reach
        out = []
        for _ in range(n):
            t = int(rng.integers(3))
            out.append((t, synthetic_reach(goals[2, t], 0.38, 0.8, geo.up, noise_m=0.004, rng=rng)))
        return out

    test = reaches(30)
    adapter = MotionAdapter(cfg)
    before = early_accuracy(adapter, test, goals, geo, frame=6)
    for target, path in reaches(12):  # each confirmed pick: the reach's evidence under the confirmed cup
        model = MotionGoalModel(cfg, goals, START_M, geo.up)
        evidence = sum(model.frame_log_likelihood(p) for p in path)
        adapter.add_reach(evidence[..., target])
    after = early_accuracy(adapter, test, goals, geo, frame=6)
    assert after >= before + 0.15, (before, after)
    assert max(adapter.update_s) < 0.2


def test_a_saved_state_reloads_bit_for_bit(tmp_path):
    cfg = MotionModelConfig()
    adapter = MotionAdapter(cfg, operator="user-seed-7")
    rng = np.random.default_rng(0)
    for _ in range(3):
        adapter.add_reach(rng.normal(0, 30, cfg.grid_shape))
    adapter.save_state(tmp_path)
    again = MotionAdapter.load_state(tmp_path, cfg, operator="user-seed-7")
    assert again.n_reaches == 3 and np.array_equal(again.weights, adapter.weights)
    ev = rng.normal(0, 30, cfg.grid_shape)
    adapter.add_reach(ev)
    again.add_reach(ev)
    assert np.array_equal(again.weights, adapter.weights)


def test_a_state_for_another_model_or_operator_is_refused(tmp_path):
    cfg = MotionModelConfig()
    MotionAdapter(cfg, operator="ana").save_state(tmp_path)
    with pytest.raises(MotionAdaptationError, match="operator 'ana'"):
        MotionAdapter.load_state(tmp_path, cfg, operator="ben")
    with pytest.raises(MotionAdaptationError, match="another motion model"):
        MotionAdapter.load_state(tmp_path, replace(cfg, noise_m=0.02))
    (tmp_path / "ien").mkdir()
    (tmp_path / "ien" / "adapter.json").write_text("{}")
    with pytest.raises(MotionAdaptationError, match="IEN adaptation state"):
        MotionAdapter.load_state(tmp_path / "ien", cfg)
    (tmp_path / "motion_adapter.json").write_text(json.dumps({"kind": "nonsense"}))
    with pytest.raises(MotionAdaptationError, match="not a motion adaptation state"):
        MotionAdapter.load_state(tmp_path, cfg)


def test_fusion_is_a_weighted_product_over_the_cups():
    pm, pi = np.array([0.7, 0.2, 0.1]), np.array([0.2, 0.6, 0.2])
    p = fuse(pm, pi, 1.0, 1.0)
    assert p == pytest.approx(pm * pi / (pm * pi).sum())
    assert fuse(pm, pi, 1.0, 0.0) == pytest.approx(pm)
    assert fuse(np.array([0.5, 0.5, 0.0]), np.array([0.4, 0.6, 0.0]), 1, 1)[2] == 0.0  # an unseen cup stays 0
    check_probabilities(p, 3)


def test_shipped_motion_and_fusion_load_and_bad_names_are_one_line():
    assert make_estimator("motion").config.track_drift_m  # the calibrated, shipped model
    assert make_estimator("fusion").config.motion_weight >= 0
    with pytest.raises(EstimatorError, match="unknown estimator 'moton'"):
        make_estimator("moton")
    with pytest.raises(EstimatorError, match="--adapt"):
        make_estimator("ien", checkpoint="checkpoints/depth-ao", adapt=True)


# ----------------------------------------------------------------------------- the CLI, end to end
@pytest.fixture(scope="module")
def three_trials(tmp_path_factory):
    from sim.record import record_dataset
    from sim.trial_maker import RecordConfig

    out = tmp_path_factory.mktemp("motion_trials")
    record_dataset(RecordConfig(out=out, seed=33, trials=3, user_seed=93), progress=False)
    return out


def test_evaluate_motion_end_to_end(three_trials, tmp_path, capsys):
    from intent.evaluate import main

    out = tmp_path / "motion.json"
    main(["--estimator", "motion", "--data", str(three_trials), "--json", str(out), "--table"])
    r = json.loads(out.read_text())
    assert r["case"] == "motion" and r["n_trials"] == 3 and r["frames"] == list(range(1, 16))
    assert set(r["th_target"]) == {"0.6", "0.8"} and len(r["th_target"]["0.6"]["f"]) == 15
    for row in r["per_trial"]:
        for p in row["probabilities"]:
            check_probabilities(p, len(p))
    assert "ours  motion" in capsys.readouterr().out


def test_evaluate_motion_adapts_and_saves_its_state(three_trials, tmp_path):
    from intent.evaluate import main

    state, png = tmp_path / "state", tmp_path / "curve.png"
    r = main(["--estimator", "motion", "--data", str(three_trials), "--adapt-first", "2",
              "--save-adapt-state", str(state), "--plot", str(png)])[0]
    import cv2

    image = cv2.imread(str(png))
    assert image is not None and image.shape[1] > 3 * image.shape[0]  # three panels: f at th 0.6, 0.8, the learning curve
    assert r["adaptation"]["reaches_learnt"] == 2 and r["n_trials"] == 1
    assert [p["adaptation_reaches"] for p in r["adaptation"]["learning_curve"]] == [0, 2]
    saved = json.loads((state / "motion_adapter.json").read_text())
    assert saved["n_reaches"] == 2 and saved["operator"] == "user-seed-93"


def one_line_error(argv, capsys) -> str:
    from intent.evaluate import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_bad_input_is_one_line_and_writes_nothing(three_trials, tmp_path, capsys):
    from sim.recording import load_trial, save_trial

    out = tmp_path / "never.json"
    assert "unknown estimator 'nope'" in one_line_error(["--estimator", "nope", "--data", str(three_trials),
                                                         "--json", str(out)], capsys)
    rgb_only = tmp_path / "rgb_only"
    rgb_only.mkdir()
    trial = load_trial(sorted(three_trials.glob("trial_*.npz"))[0])
    trial["hand_depth_mm"] = np.zeros_like(trial["hand_depth_mm"])
    save_trial(rgb_only / "trial_00000.npz", trial)
    assert "reads hand depth" in one_line_error(["--estimator", "motion", "--data", str(rgb_only),
                                                 "--json", str(out)], capsys)
    other = tmp_path / "other"
    MotionAdapter(make_estimator("motion").config, operator="someone-else").save_state(other)
    assert "someone-else" in one_line_error(["--estimator", "motion", "--data", str(three_trials), "--adapt-first", "1",
                                            "--adapt-state", str(other), "--json", str(out)], capsys)
    ien_state = tmp_path / "ien_state"
    ien_state.mkdir()
    (ien_state / "adapter.json").write_text("{}")
    assert "IEN adaptation state" in one_line_error(["--estimator", "motion", "--data", str(three_trials),
                                                    "--adapt-first", "1", "--adapt-state", str(ien_state)], capsys)
    assert not out.exists()


def test_a_bad_motion_or_fusion_folder_is_named(tmp_path):
    with pytest.raises(EstimatorError, match="--motion-checkpoint.*missing config.json"):
        make_estimator("motion", motion_checkpoint=tmp_path)
    with pytest.raises(EstimatorError, match="not a fusion config"):
        make_estimator("fusion", motion_checkpoint="checkpoints/motion")
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(EstimatorError, match="not valid JSON"):
        make_estimator("motion", motion_checkpoint=tmp_path)
