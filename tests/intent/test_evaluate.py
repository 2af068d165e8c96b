import json

import numpy as np
import pytest
import torch

from intent import evaluate
from intent.data import load_trials
from intent.evaluate import (
    PAPER_TABLE1,
    SceneOnlyBaseline,
    declare,
    evaluate_model,
    match_boxes,
    prf,
)
from intent.ien import IEN, IENConfig

from .conftest import write_trials


def test_prf_definitions():
    targets = np.array([0, 1, 0, 1])
    f, p, r = prf(np.array([0, -1, 1, 1]), targets)  # 2 correct of 3 declared, 4 trials
    assert (p, r) == (2 / 3, 0.5) and f == pytest.approx(2 * p * r / (p + r))
    assert prf(np.array([-1, -1, -1, -1]), targets) == (0.0, 0.0, 0.0)
    assert prf(np.array([1, 0, 1, 0]), targets) == (0.0, 0.0, 0.0)


def test_declare_needs_more_than_the_threshold():
    probs = np.array([[0.6, 0.4], [0.61, 0.39], [0.2, 0.8]])
    np.testing.assert_array_equal(declare(probs, 0.6), [-1, 0, 1])
    np.testing.assert_array_equal(declare(probs, 0.8), [-1, -1, -1])


def test_match_boxes():
    gt = np.array([[0, 0, 9, 9], [20, 0, 29, 9], [-1, -1, -1, -1]])
    pred = np.array([[21, 0, 30, 9], [50, 50, 55, 55], [0, 0, 8, 9]])
    np.testing.assert_array_equal(match_boxes(pred, gt), [1, -1, 0])


def test_evaluation_json_layout_table_and_plot(trial_dir, tmp_path, capsys):
    torch.manual_seed(0)
    m = IEN(IENConfig())
    m.save_pretrained(tmp_path / "ck")
    SceneOnlyBaseline(scene="ao").save(tmp_path / "ck")
    out, png = tmp_path / "m.json", tmp_path / "f.png"
    evaluate.main(["--checkpoint", str(tmp_path / "ck"), "--data", str(trial_dir), "--json", str(out),
                   "--table", "--plot", str(png)])
    r = json.loads(out.read_text())
    assert set(r["th_target"]) == {"0.6", "0.8"}
    for th in ("0.6", "0.8"):
        for key in ("f", "precision", "recall"):
            vals = r["th_target"][th][key]
            assert len(vals) == 15 and all(0 <= v <= 1 for v in vals)
    assert len(r["per_trial"]) == 6
    row = r["per_trial"][0]
    assert len(row["probabilities"]) == 15 and len(row["declared"]["0.6"]) == 15
    np.testing.assert_allclose(np.sum(row["probabilities"], 1), 1, atol=1e-3)
    assert r["baselines"]["chance"]["f"] == pytest.approx(0.5)  # 2 cups everywhere
    assert "scene_only" in r["baselines"]
    assert r["data"]["n_trials"] == 6 and r["model_config"]["modality"] == "depth"
    assert "training" not in r  # no training.json beside this model
    text = capsys.readouterr().out
    assert "paper Depth-AO" in text and "0.405" in text and "chance" in text
    assert png.stat().st_size > 1000


def test_metrics_match_a_hand_count(trial_dir):
    """Recompute precision/recall from per-trial declarations independently."""
    torch.manual_seed(2)
    m = IEN(IENConfig()).eval()
    trials = load_trials(trial_dir, m.config)
    r = evaluate_model(m, trials)
    for th in ("0.6", "0.8"):
        for k in range(15):
            d = [row["declared"][th][k] for row in r["per_trial"]]
            t = [row["target_index"] for row in r["per_trial"]]
            n_decl = sum(x >= 0 for x in d)
            correct = sum(x == y for x, y in zip(d, t))
            assert r["th_target"][th]["recall"][k] == pytest.approx(correct / len(d))
            assert r["th_target"][th]["precision"][k] == pytest.approx(correct / n_decl if n_decl else 0)


def test_learned_affordance_path_uses_the_network_output(trial_dir):
    trials = load_trials(trial_dir, IENConfig(), keep_robot_images=True)
    torch.manual_seed(3)
    m = IEN(IENConfig()).eval()
    by_rgb = {id(t.robot_rgb): t for t in trials}

    class PerfectNet:  # stands in for AffordanceNet.predict: returns ground truth, boxes reordered
        class config:
            use_depth = True

        def predict(self, rgb, depth_m):
            assert depth_m.dtype == np.float32
            t = by_rgb[id(rgb)]
            return {"affordance": t.affordance, "cup_bboxes_px": t.cup_bboxes_px[::-1].copy()}

    oracle = evaluate_model(m, trials, "oracle")
    learned = evaluate_model(m, trials, "learned", PerfectNet())
    for th in ("0.6", "0.8"):
        np.testing.assert_allclose(learned["th_target"][th]["f"], oracle["th_target"][th]["f"])

    class BlindNet:
        config = None

        def predict(self, rgb, depth_m=None):
            return {"affordance": np.zeros((120, 160), np.uint8), "cup_bboxes_px": np.zeros((0, 4), int)}

    blind = evaluate_model(m, trials, "learned", BlindNet())
    assert max(blind["th_target"]["0.6"]["recall"]) == 0.0


def test_scene_only_baseline_detects_a_leak(tmp_path):
    """Trials where the target is always the leftmost cup: the scene-only model must find it."""
    d = write_trials(tmp_path / "leaky", 12)
    trials = load_trials(d, IENConfig())
    for t in trials:
        t.target_index = int(np.argmin(t.cup_bboxes_px[:, 0]))
    b = SceneOnlyBaseline.fit(trials, "ao", 160, 120)
    acc = np.mean([b.probabilities(t.affordance, t.cup_bboxes_px, 160, 120).argmax() == t.target_index
                   for t in trials])
    assert acc == 1.0
    b.save(tmp_path)
    assert SceneOnlyBaseline.load(tmp_path).weights == b.weights


def test_bad_checkpoints_and_data(tmp_path, trial_dir):
    with pytest.raises(SystemExit, match="not an IEN checkpoint"):
        evaluate.main(["--checkpoint", str(tmp_path), "--data", str(trial_dir)])
    IEN(IENConfig(modality="rgb", hand_height=48, hand_width=64)).save_pretrained(tmp_path / "ck")
    with pytest.raises(SystemExit, match="hand_rgb"):
        evaluate.main(["--checkpoint", str(tmp_path / "ck"), "--data", str(trial_dir)])
    (tmp_path / "empty").mkdir()
    IEN(IENConfig()).save_pretrained(tmp_path / "ok")
    with pytest.raises(SystemExit, match="no trial files"):
        evaluate.main(["--checkpoint", str(tmp_path / "ok"), "--data", str(tmp_path / "empty")])


def test_paper_table_is_transcribed():
    assert PAPER_TABLE1["0.6"]["depth-ao"] == [.405, .487, .695, .745, .761, .725]
    assert PAPER_TABLE1["0.8"]["rgb-hand-o"] == [.000, .039, .113, .182, .276, .381]
