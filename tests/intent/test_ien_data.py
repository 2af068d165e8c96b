import json

import numpy as np
import pytest

from intent.data import DataError, load_trials, split_trials, trial_files
from intent.ien import IENConfig, InputConfig, scene_inputs
from intent.windows import WindowDataset
from tests.helpers import make_trial, write_trials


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
    trials = load_trials(trial_dir, IENConfig(input=InputConfig(scene="o")))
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
        load_trials(trial_dir, IENConfig(input=InputConfig(hand_height=48, hand_width=64)))
    with pytest.raises(DataError, match="affordance"):
        load_trials(trial_dir, IENConfig(input=InputConfig(robot_height=96, robot_width=128)))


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
    cfg = IENConfig(input=InputConfig(modality="rgb-hand"))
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
    changed = 0
    for i, tr in enumerate(trials):
        s = ds.mixed_scene(i, np.random.default_rng(i)).numpy()
        aff, boxes = ds.mixed_parts(i, np.random.default_rng(i))
        np.testing.assert_array_equal(s, scene_inputs(aff, boxes, cfg).numpy())  # the scene is made of these parts
        target_box = tr.cup_bboxes_px[tr.target_index].tolist()
        x0, y0, x1, y1 = target_box
        own = tr.cup_instance == tr.target_index
        # the target cup's labels and box are kept exactly
        np.testing.assert_array_equal(s[:4].argmax(0)[own], tr.affordance[own])
        assert s[4, y0:y1 + 1, x0:x1 + 1].min() == 1.0
        # 2 or 3 cups: the target and 1-2 cups of *other* trials, each with its own box and labels,
        # and nothing else
        others = [b for b in boxes.tolist() if b != target_box]
        assert len(boxes) in (2, 3) and len(others) == len(boxes) - 1
        covered = own.copy()
        for b in others:
            sources = [(j, k) for j, t in enumerate(trials) if j != i
                       for k, tb in enumerate(t.cup_bboxes_px.tolist())
                       if tb == b and np.array_equal(aff[t.cup_instance == k], t.affordance[t.cup_instance == k])]
            assert sources, f"trial {i}: box {b} is no other trial's cup"
            j, k = sources[0]
            covered |= trials[j].cup_instance == k
        assert not aff[~covered].any()
        changed += not np.array_equal(s, tr.scene.numpy())
    # the rest of the scene differs from the original trial's (the other cups came from elsewhere)
    assert changed >= 6, changed
    a = ds.mixed_scene(0, np.random.default_rng(5))
    b = ds.mixed_scene(0, np.random.default_rng(5))
    assert np.array_equal(a.numpy(), b.numpy())  # deterministic for a seed
    h1, s1, t1 = ds.batch([0, 1], seed=(1, 2))
    h0, s0, t0 = WindowDataset(trials, cfg, 10).batch([0, 1])
    assert np.array_equal(h1.numpy(), h0.numpy()) and np.array_equal(t1.numpy(), t0.numpy())
    assert not np.array_equal(s1.numpy(), s0.numpy())


def test_shift_frames_translates_every_frame_alike():
    import torch

    from intent.windows import shift_frames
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

    from intent.windows import zoom_frames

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


class _FakeAffordanceNet:
    """Stands in for AffordanceNet.predict: the ground truth seen through a net that lists
    the cups in reverse order, grows every box and cup by one pixel to the right, and
    (``miss``) does not find cup ``miss``."""

    class config:  # noqa: N801 - mirrors AffordanceNet.config.use_depth
        use_depth = True

    def __init__(self, trials, miss=None):
        self.by_image = {id(t.robot_rgb): t for t in trials}
        self.miss = miss
        self.calls = 0

    def predict(self, rgb, depth_m=None):
        assert depth_m is not None and depth_m.dtype == np.float32
        self.calls += 1
        tr = self.by_image[id(rgb)]
        aff = tr.affordance.copy()
        inst = -np.ones_like(tr.cup_instance)
        boxes, scores = [], []
        for n, k in enumerate(reversed(range(len(tr.cup_bboxes_px)))):
            if k == self.miss:
                continue
            x0, y0, x1, y1 = tr.cup_bboxes_px[k]
            aff[y0:y1 + 1, x1 + 1] = 2
            inst[tr.cup_instance == k] = len(boxes)
            inst[y0:y1 + 1, x1 + 1] = len(boxes)
            boxes.append([x0, y0, x1 + 1, y1])
            scores.append(1.0 - 0.1 * n)
        return {"affordance": aff, "cup_instance": inst,
                "cup_bboxes_px": np.array(boxes, np.int32).reshape(-1, 4),
                "scores": np.array(scores, np.float32)}


def test_learned_scenes_are_renumbered_to_the_true_cups(tmp_path):
    from intent.data import attach_learned_scenes, learned_scene
    from intent.ien import scene_inputs

    d = write_trials(tmp_path / "learned", 4, n_cups=3)
    cfg = IENConfig()
    trials = load_trials(d, cfg, keep_robot_images=True)
    net = _FakeAffordanceNet(trials)
    lv = learned_scene(trials[0], net, cfg)
    tr = trials[0]
    for k, (x0, y0, x1, y1) in enumerate(tr.cup_bboxes_px):
        assert lv["cup_bboxes_px"][k].tolist() == [x0, y0, x1 + 1, y1]  # ground-truth order
        assert (lv["cup_instance"][y0:y1 + 1, x1 + 1] == k).all()
    assert lv["scene"][4].sum() > tr.scene[4].sum()  # the scene carries the net's boxes
    np.testing.assert_array_equal(lv["scene"].numpy(),
                                  scene_inputs(lv["affordance"], lv["cup_bboxes_px"], cfg).numpy())
    # a missed cup gets a -1 row; a missed target means no learned view
    t = tr.target_index
    other = (t + 1) % 3
    assert learned_scene(tr, _FakeAffordanceNet(trials, miss=other), cfg)[
        "cup_bboxes_px"][other].tolist() == [-1] * 4
    assert learned_scene(tr, _FakeAffordanceNet(trials, miss=t), cfg) is None
    assert attach_learned_scenes(trials, net, cfg) == 4 and net.calls == 5
    assert all(x.robot_rgb is None and x.robot_depth_mm is None for x in trials)
    with pytest.raises(DataError, match="robot_rgb"):
        learned_scene(trials[0], net, cfg)


def test_windows_with_learned_scenes(tmp_path):
    from intent.data import attach_learned_scenes

    d = write_trials(tmp_path / "lw", 8, n_cups=2)
    cfg = IENConfig()
    plain = load_trials(d, cfg)
    trials = load_trials(d, cfg, keep_robot_images=True)
    attach_learned_scenes(trials, _FakeAffordanceNet(trials), cfg)
    ids = list(range(0, 48, 3))
    # learned_prob 0 (the default): the very same batches as without learned views
    a = WindowDataset(plain, cfg, 10, mix_prob=0.5, shift_px=2).batch(ids, seed=(0, 1))
    b = WindowDataset(trials, cfg, 10, mix_prob=0.5, shift_px=2).batch(ids, seed=(0, 1))
    assert all(np.array_equal(x.numpy(), y.numpy()) for x, y in zip(a, b))
    # learned_prob 1, no mixing: every scene is the net's view of the window's own trial
    ds = WindowDataset(trials, cfg, 10, learned_prob=1.0)
    _, scenes, _ = ds.batch(ids, seed=(0, 1))
    for j, s in zip(ids, scenes):
        assert np.array_equal(s.numpy(), trials[ds.index[j][0]].learned["scene"].numpy())
    # learned_prob 1 with mixing: the target cup is the net's, pasted cups are the nets' too
    ds = WindowDataset(trials, cfg, 10, mix_prob=1.0, learned_prob=1.0)
    for i, tr in enumerate(trials):
        s = ds.mixed_scene(i, np.random.default_rng(i), learned=True).numpy()
        x0, y0, x1, y1 = tr.learned["cup_bboxes_px"][tr.target_index]
        assert s[4, y0:y1 + 1, x0:x1 + 1].min() == 1.0 and s[2, y0:y1 + 1, x1].all()
        # every box in the scene is a learned one: 22 columns wide (the ground truth: 21)
        widths = [int(r.sum()) for r in s[4].T if r.any()]
        assert s[4].sum() > 0 and len(widths) % 22 == 0, widths
    # about half of the windows get the learned view at learned_prob 0.5
    ds = WindowDataset(trials, cfg, 10, learned_prob=0.5)
    _, scenes, _ = ds.batch(range(48), seed=(3, 4))
    n = sum(np.array_equal(s.numpy(), trials[ds.index[j][0]].learned["scene"].numpy())
            for j, s in enumerate(scenes))
    assert 12 <= n <= 36
    with pytest.raises(DataError, match="learned"):
        WindowDataset(plain, cfg, 10, learned_prob=0.5)
    with pytest.raises(ValueError, match="learned_prob"):
        WindowDataset(trials, cfg, 10, learned_prob=1.5)


def test_box_jitter_moves_box_edges_only(tmp_path):
    from intent.windows import jitter_boxes

    rng = np.random.default_rng(0)
    boxes = np.array([[0, 10, 20, 30], [-1, -1, -1, -1], [150, 100, 159, 119], [5, 5, 5, 5]])
    moved = np.stack([jitter_boxes(boxes, rng, 1, 160, 120) for _ in range(200)])
    assert (moved[:, 1] == -1).all()  # unseen cups stay unseen
    assert np.abs(moved - boxes).max() == 1 and (moved[:, [0, 2, 3]] >= 0).all()
    assert (moved[:, :, 2] <= 159).all() and (moved[:, :, 3] <= 119).all()
    assert (moved[:, :, 0] <= moved[:, :, 2]).all() and (moved[:, :, 1] <= moved[:, :, 3]).all()
    assert len({tuple(m[0]) for m in moved}) > 10  # edges move independently
    d = write_trials(tmp_path / "bj", 6, n_cups=2)
    cfg = IENConfig()
    trials = load_trials(d, cfg)
    ids = list(range(0, 36, 2))
    h0, s0, t0 = WindowDataset(trials, cfg, 10).batch(ids, seed=(0, 1))
    h1, s1, t1 = WindowDataset(trials, cfg, 10, box_jitter_px=1).batch(ids, seed=(0, 1))
    assert np.array_equal(h0.numpy(), h1.numpy()) and np.array_equal(t0.numpy(), t1.numpy())
    assert np.array_equal(s0[:, :4].numpy(), s1[:, :4].numpy())  # the masks are untouched
    assert not np.array_equal(s0[:, 4].numpy(), s1[:, 4].numpy())
    assert np.abs(s1[:, 4].sum((1, 2)) - s0[:, 4].sum((1, 2))).max() <= 2 * (2 * 32 + 2 * 22)
    with pytest.raises(ValueError, match="box_jitter_px"):
        WindowDataset(trials, cfg, 10, box_jitter_px=-1)


def test_label_noise_moves_boundaries_by_one_pixel(trial_dir):
    from intent.windows import jitter_labels

    tr = load_trials(trial_dir, IENConfig())[0]
    aff = tr.affordance
    out = jitter_labels(aff, np.random.default_rng(0), 0.5)
    changed = out != aff
    assert changed.any() and out.dtype == aff.dtype
    # only boundary pixels change, and only to a label found next to them
    pad = np.pad(aff, 1, mode="edge")
    nb = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])
    assert ((nb == out[None]).any(0) | ~changed).all()
    assert (nb[:, changed] != aff[changed]).any(0).all()
    interior = (nb == aff[None]).all(0)
    assert not changed[interior].any()
    np.testing.assert_array_equal(jitter_labels(aff, np.random.default_rng(0), 0.0), aff)
    cfg = IENConfig()
    trials = load_trials(trial_dir, cfg)
    h0, s0, _ = WindowDataset(trials, cfg, 10).batch([0, 7], seed=(0, 1))
    h1, s1, _ = WindowDataset(trials, cfg, 10, label_noise=0.3).batch([0, 7], seed=(0, 1))
    assert np.array_equal(s0[:, 4].numpy(), s1[:, 4].numpy())  # the boxes are untouched
    assert not np.array_equal(s0[:, :4].numpy(), s1[:, :4].numpy())
    np.testing.assert_allclose(s1[:, :4].sum(1).numpy(), 1)  # still one label per pixel
