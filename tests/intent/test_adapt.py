"""Operator adaptation (intent.adapt, intent.evaluate --adapt-first, the ien-adaptive estimator)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from intent.adapt import AdaptationError, AdaptConfig, OperatorAdapter, Reach, checkpoint_id
from intent.data import load_trials
from intent.estimators import AdaptiveIENEstimator, Perception, check_probabilities, make_estimator
from intent.evaluate import trial_probabilities
from intent.evaluate_adapt import curve_points, evaluate_adaptive
from sim.recording import save_trial
from tests.helpers import MPL_BLUE, color_mask, make_trial, read_rgb, write_trials

REPO = Path(__file__).resolve().parents[2]
CKPT = REPO / "checkpoints" / "depth-ao"
FAST = AdaptConfig(steps_per_update=2, batch_reaches=2, decode_steps=3, window_frames=8)


def reach_of(trial) -> Reach:
    return Reach(trial.hand, trial.hand_mask, trial.affordance, trial.cup_bboxes_px, trial.target_index)


@pytest.fixture(scope="module")
def trials(trial_dir):
    return load_trials(trial_dir, OperatorAdapter.from_pretrained(CKPT).model.config)


def test_an_update_moves_the_estimate_towards_the_confirmed_cup_and_leaves_the_checkpoint(trials):
    shipped = (CKPT / "model.safetensors").read_bytes()
    adapter = OperatorAdapter.from_pretrained(CKPT, AdaptConfig(steps_per_update=8, batch_reaches=1, lr=3e-3))
    t = trials[0]
    other = 1 - t.target_index  # the shipped IEN names this synthetic trial's target: confirm the other cup
    before = trial_probabilities(adapter.model, t, t.affordance, t.cup_bboxes_px, 8)[-1, other]
    adapter.add_reach(Reach(t.hand, None, t.affordance, t.cup_bboxes_px, other))
    after = trial_probabilities(adapter.model, t, t.affordance, t.cup_bboxes_px, 8)[-1, other]
    assert after > before + 0.05, (before, after)
    assert adapter.n_reaches == 1 and adapter.last_update_s > 0
    assert (CKPT / "model.safetensors").read_bytes() == shipped  # the shipped checkpoint is never written


def test_a_reloaded_state_continues_exactly_as_an_unbroken_session(trials, tmp_path):
    unbroken = OperatorAdapter.from_pretrained(CKPT, FAST, operator="synthetic")
    broken = OperatorAdapter.from_pretrained(CKPT, FAST, operator="synthetic")
    for t in trials[:2]:
        unbroken.add_reach(reach_of(t))
        broken.add_reach(reach_of(t))
    broken.save_state(tmp_path / "op")
    meta = json.loads((tmp_path / "op" / "adapter.json").read_text())
    assert meta["checkpoint_sha256"] == checkpoint_id(CKPT) and meta["n_reaches"] == 2
    resumed = OperatorAdapter.load_state(tmp_path / "op", CKPT)
    assert resumed.operator == "synthetic" and resumed.config == FAST and len(resumed.reaches) == 2
    for a in (unbroken, resumed):
        a.add_reach(reach_of(trials[2]))
    for (name, p), q in zip(unbroken.model.state_dict().items(), resumed.model.state_dict().values()):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-6, msg=name)


def test_bad_states_are_one_line_errors(trials, tmp_path):
    adapter = OperatorAdapter.from_pretrained(CKPT, FAST)
    adapter.add_reach(reach_of(trials[0]))
    adapter.save_state(tmp_path / "op")
    with pytest.raises(AdaptationError, match="saved for another checkpoint"):
        OperatorAdapter.load_state(tmp_path / "op", REPO / "checkpoints" / "depth-o")
    with pytest.raises(AdaptationError, match="holds a model checkpoint"):
        adapter.save_state(CKPT)
    with pytest.raises(AdaptationError, match="not an adaptation state"):
        OperatorAdapter.load_state(tmp_path, CKPT)
    (tmp_path / "op" / "adapter.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(AdaptationError, match="not a readable safetensors"):
        OperatorAdapter.load_state(tmp_path / "op", CKPT)
    (tmp_path / "op" / "adapter.json").write_text("{")
    with pytest.raises(AdaptationError, match="not valid JSON"):
        OperatorAdapter.load_state(tmp_path / "op", CKPT)
    with pytest.raises(AdaptationError, match="not a visible cup box"):
        adapter.add_reach(Reach(trials[0].hand, None, trials[0].affordance, trials[0].cup_bboxes_px, 5))


def test_protocol_learns_the_first_k_and_tests_on_the_rest(trials):
    result, adapter = evaluate_adaptive(CKPT, trials, 3, config=FAST)
    a = result["adaptation"]
    assert result["n_trials"] == 3 and a["n_test"] == 3 and adapter.n_reaches == 3
    assert [p["adaptation_reaches"] for p in a["learning_curve"]] == [0, 3]
    assert a["online"]["n_trials"] == 3 and set(result["th_target"]) == {"0.6", "0.8"}
    assert len(result["th_target"]["0.6"]["f"]) == 15
    assert curve_points(25) == [0, 5, 10, 20, 25] and curve_points(0) == [0]
    with pytest.raises(AdaptationError, match="leaves no test trial"):
        evaluate_adaptive(CKPT, trials, len(trials), config=FAST)


def test_the_cli_refuses_mixed_operators_and_too_large_k(tmp_path):
    data = write_trials(tmp_path / "d", 3)
    other = make_trial(99)
    other["user_style"] = {"name": "someone-else"}
    save_trial(data / "trial_0009.npz", other)

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "intent.evaluate", "--checkpoint", str(CKPT), "--data",
                               str(data), *args], capture_output=True, text=True, cwd=REPO)

    r = cli("--adapt-first", "1")
    assert r.returncode != 0 and "mixes 2 operators (someone-else, synthetic)" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    (data / "trial_0009.npz").unlink()
    r = cli("--adapt-first", "7")
    assert r.returncode != 0 and "--adapt-first 7 leaves no test trial: the folder has 3" in r.stderr
    r = cli("--adapt-state", str(tmp_path))
    assert r.returncode != 0 and "go with --adapt-first" in r.stderr


def test_ien_adaptive_learns_each_confirmed_reach_between_picks(trials, tmp_path):
    est = make_estimator("ien-adaptive", checkpoint=CKPT)
    assert isinstance(est, AdaptiveIENEstimator)
    weights = [p.detach().clone() for p in est.adapter.model.parameters()]
    for i, t in enumerate(trials[:2]):
        p = Perception(t.affordance, t.cup_bboxes_px, tuple(np.zeros(3) for _ in t.cup_bboxes_px), np.zeros(2), (0, i))
        est.reset(p)
        assert est.adapter.n_reaches == i  # the previous pick was learnt at this reset, not before
        for frame in t.hand[:10]:
            check_probabilities(est.step(frame), len(t.cup_bboxes_px))
        est.confirmed(t.target_index)
    est.finish()
    assert est.adapter.n_reaches == 2 and len(est.update_s) == 2
    assert any(not torch.equal(w, p) for w, p in zip(weights, est.adapter.model.parameters()))
    est.adapter.save_state(tmp_path / "op")
    again = make_estimator("ien-adaptive", checkpoint=CKPT, adapt_state=tmp_path / "op")
    assert again.adapter.n_reaches == 2


def test_commit_utility_scores_the_first_commit_as_the_robot_would_make_it():
    from intent.adapt import commit_utility

    p = np.array([[0.5, 0.5], [0.7, 0.3], [0.8, 0.2], [0.1, 0.9], [0.1, 0.9]])
    assert commit_utility(p, 0, 0.6, 2) == pytest.approx(1 - 2 / 5)  # cup 0 above 0.6 on frames 2 and 3
    assert commit_utility(p, 1, 0.6, 2) == -1.0  # ... a wrong commit, whatever comes later
    assert commit_utility(p, 1, 0.6, 3) == 0.0  # three frames needed: cup 1 holds only two
    assert commit_utility(p[[1, 0, 2]], 0, 0.6, 2) == 0.0  # not consecutive


def test_the_cli_writes_the_adaptation_json_and_the_learning_curve_panel(trial_dir, tmp_path):
    from intent import evaluate

    out, png = tmp_path / "m.json", tmp_path / "m.png"
    (result,) = evaluate.main(["--checkpoint", str(CKPT), "--data", str(trial_dir), "--adapt-first", "2",
                               "--json", str(out), "--plot", str(png)])
    saved = json.loads(out.read_text())
    assert saved["adaptation"]["adapt_first"] == 2 and saved["n_trials"] == 4
    assert [p["adaptation_reaches"] for p in saved["adaptation"]["learning_curve"]] == [0, 2]
    img = read_rgb(png)  # three panels: f per threshold, then the learning curve (matplotlib's first colour)
    assert img.shape[1] > 2.5 * img.shape[0]
    assert color_mask(img, MPL_BLUE)[:, 2 * img.shape[1] // 3:].sum() > 20, "no learning curve in the third panel"
