import json

import numpy as np
import pytest

from intent.data import DataError, WindowDataset, load_trials, split_trials, trial_files
from intent.ien import IENConfig

from .conftest import make_trial, write_trials


def test_windows_follow_the_paper(trial_dir):
    cfg = IENConfig()
    trials = load_trials(trial_dir, cfg)
    ds = WindowDataset(trials, cfg, window_frames=10)
    assert len(ds) == len(trials) * (16 - 10)  # paper: 60 frames -> 50 windows
    hand, scene, target = ds.batch([0, 7])
    assert hand.shape == (2, 10, 1, 60, 80) and scene.shape == (2, 5, 120, 160)
    assert target.shape == (2, 120, 160)
    np.testing.assert_allclose(target.sum((-1, -2)).numpy(), 1, atol=1e-5)
    # window 7 is trial 1 from frame 1
    i, s = ds.index[7]
    assert (i, s) == (1, 1)
    # the target Gaussian sits on the designated cup
    tr = trials[1]
    y, x = np.unravel_index(int(target[1].argmax()), (120, 160))
    x0, y0, x1, y1 = tr.cup_bboxes_px[tr.target_index]
    assert x0 <= x <= x1 and y0 <= y <= y1


def test_split_is_by_trial_and_deterministic(trial_dir):
    trials = load_trials(trial_dir, IENConfig(scene="o"))
    a_train, a_val = split_trials(trials, 0.34, seed=1)
    b_train, b_val = split_trials(trials, 0.34, seed=1)
    assert [t.name for t in a_val] == [t.name for t in b_val] and len(a_val) == 2
    assert not {t.name for t in a_val} & {t.name for t in a_train}


def test_index_json_and_empty_folders(tmp_path):
    with pytest.raises(DataError, match="no trial files"):
        trial_files(tmp_path)
    with pytest.raises(DataError, match="does not exist"):
        trial_files(tmp_path / "missing")
    write_trials(tmp_path, 3)
    (tmp_path / "index.json").write_text(json.dumps({"trials": [{"file": "trial_0002.npz"}]}))
    assert [p.name for p in trial_files(tmp_path)] == ["trial_0002.npz"]
    (tmp_path / "index.json").write_text(json.dumps(["nope.npz"]))
    with pytest.raises(DataError, match="nope.npz"):
        trial_files(tmp_path)


def test_data_that_does_not_match_the_model(trial_dir):
    with pytest.raises(DataError, match="hand_depth_mm"):
        load_trials(trial_dir, IENConfig(hand_height=48, hand_width=64))
    with pytest.raises(DataError, match="affordance"):
        load_trials(trial_dir, IENConfig(robot_height=96, robot_width=128))


def test_bad_trials_are_named(tmp_path):
    from sim.recording import save_trial
    t = make_trial(0)
    t["cup_bboxes_px"][t["target_index"]] = -1  # the target cup is out of the robot's view
    save_trial(tmp_path / "bad.npz", t)
    with pytest.raises(DataError, match="bad.npz.*not visible"):
        load_trials(tmp_path, IENConfig())
    (tmp_path / "bad.npz").write_bytes(b"garbage")
    with pytest.raises(DataError, match="bad.npz"):
        load_trials(tmp_path, IENConfig())


def test_rgb_hand_with_recorded_masks(trial_dir):
    cfg = IENConfig(modality="rgb-hand")
    trials = load_trials(trial_dir, cfg, hand_mask_source="recorded")
    ds = WindowDataset(trials, cfg)
    hand, _, _ = ds.batch([0])
    assert hand.shape == (1, 10, 4, 60, 80)
    np.testing.assert_array_equal(hand[0, :, 3].numpy() > 0, trials[0].hand_mask[:10])


def test_too_short_trials(tmp_path):
    write_trials(tmp_path, 2, n_frames=6)
    cfg = IENConfig()
    with pytest.raises(DataError, match="fewer than"):
        WindowDataset(load_trials(tmp_path, cfg), cfg, window_frames=10)


def test_scene_mixing_keeps_the_target_and_pastes_other_cups(tmp_path):
    d = write_trials(tmp_path / "mix", 8, n_cups=2)
    cfg = IENConfig()
    trials = load_trials(d, cfg)
    ds = WindowDataset(trials, cfg, window_frames=10, mix_prob=1.0)
    for i, tr in enumerate(trials):
        rng = np.random.default_rng(i)
        s = ds.mixed_scene(i, rng).numpy()
        x0, y0, x1, y1 = tr.cup_bboxes_px[tr.target_index]
        own = tr.cup_instance == tr.target_index
        # the target cup's labels are kept exactly
        np.testing.assert_array_equal(s[:4].argmax(0)[own], tr.affordance[own])
        assert s[4, y0:y1 + 1, x0:x1 + 1].min() == 1.0
        # the rest of the scene differs from the original trial's (other cups came from elsewhere)
        assert s[4].sum() >= (x1 - x0 + 1) * (y1 - y0 + 1)
    a = ds.mixed_scene(0, np.random.default_rng(5))
    b = ds.mixed_scene(0, np.random.default_rng(5))
    assert np.array_equal(a.numpy(), b.numpy())  # deterministic for a seed
    h1, s1, t1 = ds.batch([0, 1], seed=(1, 2))
    h0, s0, t0 = WindowDataset(trials, cfg, 10).batch([0, 1])
    assert np.array_equal(h1.numpy(), h0.numpy()) and np.array_equal(t1.numpy(), t0.numpy())
    assert not np.array_equal(s1.numpy(), s0.numpy())


def test_shift_frames_translates_every_frame_alike():
    import torch

    from intent.data import shift_frames
    x = torch.zeros(3, 1, 60, 80)
    x[:, :, 30, 40] = 1.0
    y = shift_frames(x, 3, -2)
    assert y.shape == x.shape
    assert all(float(y[t, 0, 28, 43]) == 1.0 and float(y[t].sum()) == 1.0 for t in range(3))
    assert torch.equal(shift_frames(x, 0, 0), x)


def test_time_stretch_plays_windows_at_other_speeds(trial_dir):
    import torch

    from intent.data import trial_hand_inputs

    cfg = IENConfig()
    trials = load_trials(trial_dir, cfg)
    tr = trials[0]  # 16 frames
    ds = WindowDataset(trials, cfg, window_frames=4, time_stretch=0.5)
    full = trial_hand_inputs(tr, cfg)
    rates = set()
    for k in range(20):
        rng = np.random.default_rng(k)
        rate = float(np.exp(np.random.default_rng(k).uniform(-1, 1) * np.log1p(0.5)))
        start = 10
        w = ds.stretched_window(tr, start, rng)
        assert w.shape == (4, *full.shape[1:])
        # frame j = the trial at time s + rate * j, linearly interpolated; never past the end
        s = int(min(start, max(np.floor(tr.n_frames - 1 - 3 * rate), 0)))
        assert s + 3 * rate <= tr.n_frames - 1 + 1e-9
        for j in range(4):
            p = s + rate * j
            i0 = int(np.floor(p))
            i1 = min(i0 + 1, tr.n_frames - 1)
            want = full[i0] * (1 - (p - i0)) + full[i1] * (p - i0)
            torch.testing.assert_close(w[j], want, atol=1e-5, rtol=0)
        rates.add(round(rate, 3))
    assert min(rates) < 0.8 and max(rates) > 1.25  # both slower and faster playback
    # no stretch: the plain window
    plain = WindowDataset(trials, cfg, window_frames=4)
    h, _, _ = plain.batch([0], seed=(0, 0))
    torch.testing.assert_close(h[0], full[0:4])
    with pytest.raises(ValueError, match="time_stretch"):
        WindowDataset(trials, cfg, window_frames=4, time_stretch=-0.1)


def test_zoom_frames_scales_about_the_centre(trial_dir):
    import torch

    from intent.data import zoom_frames

    x = torch.zeros(3, 1, 60, 80)
    x[:, :, 26:34, 36:44] = 1.0  # an 8x8 blob at the centre
    big, small = zoom_frames(x, 1.25), zoom_frames(x, 0.8)
    assert float(big.sum()) == pytest.approx(float(x.sum()) * 1.25 ** 2, rel=0.05)
    assert float(small.sum()) == pytest.approx(float(x.sum()) * 0.8 ** 2, rel=0.1)
    torch.testing.assert_close(big[0], big[2])  # the same zoom for every frame
    # the centre stays put: the blob's centroid does not move
    ys, xs = torch.meshgrid(torch.arange(60.0), torch.arange(80.0), indexing="ij")
    for im in (x[0, 0], big[0, 0], small[0, 0]):
        assert float((im * xs).sum() / im.sum()) == pytest.approx(39.5, abs=0.05)
        assert float((im * ys).sum() / im.sum()) == pytest.approx(29.5, abs=0.05)
    assert zoom_frames(x, 1.0) is x
    cfg = IENConfig()
    with pytest.raises(ValueError, match="zoom"):
        WindowDataset(load_trials(trial_dir, cfg), cfg, window_frames=4, zoom=1.5)
