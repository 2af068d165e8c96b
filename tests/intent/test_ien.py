import json

import numpy as np
import pytest
import torch

from intent.ien import (
    IEN,
    CheckpointError,
    IENConfig,
    InputConfig,
    cup_probabilities,
    gaussian_target,
    hand_inputs,
    kl_loss,
    scene_inputs,
)
from tests.helpers import make_trial


def _model(modality="depth", scene="ao", seed=0):
    torch.manual_seed(seed)
    return IEN(IENConfig(input=InputConfig(modality=modality, scene=scene))).eval()


def _inputs(model, trial, k=5):
    cfg = model.config
    key = "hand_depth_mm" if cfg.input.modality == "depth" else "hand_rgb"
    hand = hand_inputs(trial[key][:k], cfg, trial["hand_mask"][:k])[None]
    scene = scene_inputs(trial["affordance"], trial["cup_bboxes_px"], cfg)[None]
    return hand, scene


def test_config_rejects_unknown_modality_and_scene():
    with pytest.raises(ValueError, match="modality"):
        IENConfig(input=InputConfig(modality="thermal"))
    with pytest.raises(ValueError, match="scene"):
        IENConfig(input=InputConfig(scene="x"))


def test_every_config_field_has_a_reason():
    from sim.config_groups import settings_of
    for s in settings_of(IENConfig):
        assert len(s.field.metadata.get("help", "")) > 10, s.name


@pytest.mark.parametrize("modality", ["depth", "rgb", "rgb-hand"])
@pytest.mark.parametrize("scene", ["ao", "o"])
def test_forward_gives_normalised_heatmaps(modality, scene):
    m = _model(modality, scene)
    hand, sc = _inputs(m, make_trial(1))
    assert sc.shape[1] == (5 if scene == "ao" else 1)
    with torch.no_grad():
        logits, (h, c, ref) = m(hand, sc)
    assert logits.shape == (1, 5, 30, 40)
    hm = m.heatmap(logits)
    assert hm.shape == (1, 5, 120, 160)
    assert torch.isfinite(hm).all()
    np.testing.assert_allclose(hm.sum((-1, -2)).numpy(), 1.0, atol=1e-5)
    assert (hm >= 0).all()


def test_decode_steps_select_the_same_heatmaps():
    m = _model()
    hand, sc = _inputs(m, make_trial(2), k=6)
    with torch.no_grad():
        full, _ = m(hand, sc)
        part, _ = m(hand, sc, decode_steps=[1, 5])
    torch.testing.assert_close(part, full[:, [1, 5]])
    with pytest.raises(ValueError, match="decode_steps"):
        m(hand, sc, decode_steps=[6])


def test_heatmap_raises_on_nan():
    m = _model()
    with pytest.raises(FloatingPointError, match="NaN"):
        m.heatmap(torch.full((1, 30, 40), float("nan")))


def test_save_and_load_round_trip(tmp_path):
    m = _model("rgb-hand", "o", seed=3)
    m.train()
    m.save_pretrained(tmp_path / "m")
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["config.json", "model.safetensors"]
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    assert cfg["modality"] == "rgb-hand" and cfg["scene"] == "o"
    m2 = IEN.from_pretrained(tmp_path / "m")
    assert not m2.training
    hand, sc = _inputs(m2, make_trial(4))
    with torch.no_grad():
        torch.testing.assert_close(m.eval()(hand, sc)[0], m2(hand, sc)[0])


@pytest.fixture
def saved(tmp_path):
    _model().save_pretrained(tmp_path / "ck")
    return tmp_path / "ck"


def test_missing_files_are_named(saved, tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        IEN.from_pretrained(tmp_path / "nowhere")
    (saved / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="model.safetensors"):
        IEN.from_pretrained(saved)
    (saved / "config.json").unlink()
    with pytest.raises(CheckpointError, match="config.json"):
        IEN.from_pretrained(saved)


def test_corrupted_weights(saved):
    p = saved / "model.safetensors"
    p.write_bytes(p.read_bytes()[:500])
    with pytest.raises(CheckpointError, match="safetensors"):
        IEN.from_pretrained(saved)


def test_corrupted_config(saved):
    (saved / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        IEN.from_pretrained(saved)
    (saved / "config.json").write_text(json.dumps({"model_type": "something-else"}))
    with pytest.raises(CheckpointError, match="not an IEN config"):
        IEN.from_pretrained(saved)


def test_config_that_does_not_match_the_weights(saved):
    cfg = json.loads((saved / "config.json").read_text())
    cfg["lstm_hidden"] = 24
    (saved / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="shape"):
        IEN.from_pretrained(saved)
    cfg["lstm_hidden"] = 16
    cfg["modality"] = "sonar"
    (saved / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="modality"):
        IEN.from_pretrained(saved)


def test_nan_weights_are_rejected(saved):
    from safetensors.torch import load_file, save_file
    state = load_file(str(saved / "model.safetensors"))
    k = next(iter(state))
    state[k] = torch.full_like(state[k], float("nan"))
    save_file(state, str(saved / "model.safetensors"))
    with pytest.raises(CheckpointError, match="NaN"):
        IEN.from_pretrained(saved)


def test_hand_input_validation():
    cfg = IENConfig(input=InputConfig(modality="depth"))
    t = make_trial(0)
    x = hand_inputs(t["hand_depth_mm"], cfg)
    assert x.shape == (16, 1, 60, 80) and 0 <= float(x.min()) and float(x.max()) <= 1
    with pytest.raises(ValueError, match="uint16"):
        hand_inputs(t["hand_depth_mm"].astype(np.float32), cfg)
    with pytest.raises(ValueError, match="shape"):
        hand_inputs(t["hand_depth_mm"][:, :30], cfg)
    rgb_cfg = IENConfig(input=InputConfig(modality="rgb-hand"))
    with pytest.raises(ValueError, match="hand_mask"):
        hand_inputs(t["hand_rgb"], rgb_cfg)
    with pytest.raises(ValueError, match="uint8"):
        hand_inputs(t["hand_rgb"].astype(np.int32), rgb_cfg, t["hand_mask"])
    x = hand_inputs(t["hand_rgb"], rgb_cfg, t["hand_mask"])
    assert x.shape == (16, 4, 60, 80)
    # outside the hand the rgb-hand input is zero
    assert float(x[:, :3][(~torch.from_numpy(t["hand_mask"]))[:, None].expand(-1, 3, -1, -1)].abs().max()) == 0


def test_scene_inputs_one_hot_and_box_mask():
    t = make_trial(5)
    cfg = IENConfig(input=InputConfig(scene="ao"))
    s = scene_inputs(t["affordance"], t["cup_bboxes_px"], cfg)
    assert s.shape == (5, 120, 160)
    np.testing.assert_array_equal(s[:4].argmax(0).numpy(), t["affordance"])
    boxes = np.zeros((120, 160), np.float32)  # the box channel is exactly the union of the cup boxes
    for x0, y0, x1, y1 in t["cup_bboxes_px"]:
        boxes[y0:y1 + 1, x0:x1 + 1] = 1.0
    assert boxes.sum() > 0
    np.testing.assert_array_equal(s[4].numpy(), boxes)
    so = scene_inputs(None, t["cup_bboxes_px"], IENConfig(input=InputConfig(scene="o")))
    torch.testing.assert_close(so[0], s[4])
    bad = t["affordance"].copy()
    bad[0, 0] = 7
    with pytest.raises(ValueError, match="labels"):
        scene_inputs(bad, t["cup_bboxes_px"], cfg)
    with pytest.raises(ValueError, match="outside"):
        scene_inputs(t["affordance"], np.array([[150, 10, 170, 20]]), cfg)


def test_cup_probabilities():
    hm = np.zeros((120, 160))
    hm[10, 10] = 0.3
    hm[50, 100] = 0.1
    hm[0, 159] = 0.6  # outside every box: ignored
    boxes = np.array([[5, 5, 15, 15], [90, 40, 110, 60], [-1, -1, -1, -1]])
    p = cup_probabilities(hm, boxes)
    np.testing.assert_allclose(p, [0.75, 0.25, 0.0])
    with pytest.raises(FloatingPointError):
        cup_probabilities(np.full((120, 160), np.nan), boxes)


def test_gaussian_target_and_grid_target():
    cfg = IENConfig()
    g = gaussian_target(np.array([40, 60, 60, 80]), cfg, 5.0)
    assert abs(g.sum() - 1) < 1e-5
    assert np.unravel_index(g.argmax(), g.shape) == (70, 50)
    m = IEN(cfg)
    gt = m.grid_target(torch.from_numpy(g)[None])
    assert gt.shape == (1, 30, 40) and abs(float(gt.sum()) - 1) < 1e-5
    # KL of a distribution with itself is 0; with anything else it is positive
    logits = torch.log(gt.clamp_min(1e-12))
    assert float(kl_loss(logits, gt)) < 1e-5
    assert float(kl_loss(torch.zeros_like(gt), gt)) > 0.5
    with pytest.raises(ValueError, match="not visible"):
        gaussian_target(np.array([-1, -1, -1, -1]), cfg, 5.0)


def test_model_is_small():
    for modality in ("depth", "rgb", "rgb-hand"):
        n = IEN(IENConfig(input=InputConfig(modality=modality))).n_parameters()
        assert n * 4 < 3_000_000 / 2, n  # weights well under the 3 MB budget
