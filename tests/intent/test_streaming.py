import numpy as np
import pytest
import torch

from intent.ien import IEN, IENConfig, InputConfig, hand_inputs, scene_inputs
from intent.streaming import StreamingEstimator
from tests.helpers import make_trial


@pytest.mark.parametrize("modality", ["depth", "rgb-hand"])
def test_frame_by_frame_equals_first_k_frames_at_once(modality):
    torch.manual_seed(0)
    model = IEN(IENConfig(input=InputConfig(modality=modality))).eval()
    t = make_trial(3, n_frames=8, n_cups=3)
    key = "hand_depth_mm" if modality == "depth" else "hand_rgb"
    est = StreamingEstimator(model)
    est.reset(affordance=t["affordance"], cup_bboxes_px=t["cup_bboxes_px"])
    streamed = [est.step(t[key][k], t["hand_mask"][k]) for k in range(8)]
    assert est.n_frames == 8
    scene = scene_inputs(t["affordance"], t["cup_bboxes_px"], model.config)[None]
    for k in (1, 4, 8):
        with torch.no_grad():
            logits, _ = model(hand_inputs(t[key][:k], model.config, t["hand_mask"][:k])[None], scene,
                              decode_steps=[k - 1])
        batch = model.heatmap(logits)[0, 0].numpy()
        np.testing.assert_allclose(streamed[k - 1], batch, rtol=1e-4, atol=1e-8)
    p = est.probabilities(streamed[-1])
    assert p.shape == (3,) and abs(p.sum() - 1) < 1e-9


def test_reset_clears_the_state_and_accepts_an_observation_dict():
    torch.manual_seed(1)
    est = StreamingEstimator(IEN(IENConfig()))
    t = make_trial(4)
    obs = {"affordance": t["affordance"], "cup_bboxes_px": t["cup_bboxes_px"]}
    est.reset(obs)
    a = [est.step(f) for f in t["hand_depth_mm"][:3]]
    est.reset(obs)
    b = [est.step(f) for f in t["hand_depth_mm"][:3]]
    np.testing.assert_array_equal(a[2], b[2])
    assert not np.array_equal(a[0], a[2])  # the state does carry over between steps
    assert a[0].dtype == np.float32 and a[0].shape == (120, 160)


def test_bad_use_is_reported():
    est = StreamingEstimator(IEN(IENConfig()))
    t = make_trial(5)
    with pytest.raises(RuntimeError, match="reset"):
        est.step(t["hand_depth_mm"][0])
    est.reset(affordance=t["affordance"], cup_bboxes_px=t["cup_bboxes_px"])
    with pytest.raises(ValueError, match="shape"):
        est.step(t["hand_depth_mm"][0][:40])
    with pytest.raises(ValueError, match="uint16"):
        est.step(t["hand_depth_mm"][0].astype(np.float32))
    with pytest.raises(ValueError, match="one frame"):
        est.step(t["hand_depth_mm"][0][None, None])


def test_rgb_hand_uses_the_extractor_when_no_mask_is_given():
    calls = []

    def extractor(rgb):
        calls.append(rgb.shape)
        return rgb[..., 0] > 100

    est = StreamingEstimator(IEN(IENConfig(input=InputConfig(modality="rgb-hand"))), hand_extractor=extractor)
    t = make_trial(6)
    est.reset(affordance=t["affordance"], cup_bboxes_px=t["cup_bboxes_px"])
    hm = est.step(t["hand_rgb"][0])
    assert calls == [(60, 80, 3)] and abs(float(hm.sum()) - 1) < 1e-5


def test_horizon_keeps_the_history_within_the_training_window():
    """With horizon_frames=H the first H heatmaps are the unbounded stream's; after that each
    heatmap equals IEN.forward over the frames since the oldest live state started (a state
    starts every H/2 frames and is dropped after H frames), so the history is H/2+1 .. H."""
    torch.manual_seed(2)
    model = IEN(IENConfig()).eval()
    H, n = 4, 11
    t = make_trial(5, n_frames=n, n_cups=2)
    unbounded, windowed = StreamingEstimator(model), StreamingEstimator(model, horizon_frames=H)
    for est in (unbounded, windowed):
        est.reset(affordance=t["affordance"], cup_bboxes_px=t["cup_bboxes_px"])
    scene = scene_inputs(t["affordance"], t["cup_bboxes_px"], model.config)[None]
    histories = []
    for k in range(n):
        a = unbounded.step(t["hand_depth_mm"][k])
        b = windowed.step(t["hand_depth_mm"][k])
        histories.append(windowed.history_frames)
        if k < H:
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-9)
        start = k + 1 - windowed.history_frames
        with torch.no_grad():
            logits, _ = model(hand_inputs(t["hand_depth_mm"][start:k + 1], model.config)[None], scene,
                              decode_steps=[k - start])
        np.testing.assert_allclose(b, model.heatmap(logits)[0, 0].numpy(), rtol=1e-4, atol=1e-8)
    assert histories == [1, 2, 3, 4, 3, 4, 3, 4, 3, 4, 3]
    assert not np.allclose(a, b)  # the unbounded stream has drifted elsewhere
    with pytest.raises(ValueError, match="horizon_frames"):
        StreamingEstimator(model, horizon_frames=1)
