"""AffordanceNet: shapes, instance targets <-> grouping, input validation, save/load, learning."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from intent.affordance_net import (
    AffordanceNet,
    AffordanceNetConfig,
    affordance_loss,
    assign_to_cups,
    box_iou,
    decode_outputs,
    find_centers,
    frames_to_tensor,
    instance_targets,
)
from sim.checkpoint import CheckpointNotFound
from tests.helpers import H, W, synthetic_depth, synthetic_labels, synthetic_rgb

torch.set_num_threads(1)

TOUCHING = [(40, 30, 1), (68, 40, -1), (120, 20, 1)]  # cups 0 and 1 overlap in the image


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return AffordanceNet(AffordanceNetConfig()).eval()


def _frame(seed=0, cups=TOUCHING):
    aff, inst, boxes = synthetic_labels(cups)
    rgb = synthetic_rgb(aff, inst, np.random.default_rng(seed))
    return rgb, synthetic_depth(inst), aff, inst, boxes


def test_forward_shapes(model):
    x = torch.randn(2, 4, H, W)
    out = model(x)
    assert out["semantic_logits"].shape == (2, 4, H, W)
    assert out["center_logits"].shape == (2, 1, H // 2, W // 2)
    assert out["offsets"].shape == (2, 2, H // 2, W // 2)


def test_rgb_only_variant_has_three_input_channels():
    m = AffordanceNet(AffordanceNetConfig(use_depth=False)).eval()
    rgb, _, *_ = _frame()
    assert m.make_input(rgb).shape == (1, 3, H, W)
    out = m.predict(rgb)
    assert out["affordance"].shape == (H, W)


def test_predict_output_contract(model):
    rgb, depth, *_ = _frame()
    out = model.predict(rgb, depth)
    assert out["affordance"].dtype == np.uint8 and out["affordance"].shape == (H, W)
    assert out["cup_instance"].dtype == np.int16 and out["cup_instance"].shape == (H, W)
    assert out["cup_bboxes_px"].dtype == np.int32 and out["cup_bboxes_px"].shape[1:] == (4,)
    assert out["scores"].shape == (len(out["cup_bboxes_px"]),)
    assert out["affordance"].max() <= 3
    # instances live only on cup pixels
    assert not ((out["cup_instance"] >= 0) & (out["affordance"] == 0)).any()


def test_instance_targets_decode_back_to_the_ground_truth():
    """Perfect head outputs (the training targets) must group into the true cups, including
    the two that overlap in the image: the property the instance head exists for."""
    cfg = AffordanceNetConfig()
    aff, inst, boxes = synthetic_labels(TOUCHING)
    heat, offsets, weight = instance_targets(inst, cfg)
    centers, scores = find_centers(heat, cfg)
    assert len(centers) == 3
    assert np.allclose(scores, 1.0)
    assert weight.sum() == (inst[::2, ::2] >= 0).sum()
    out = decode_outputs(aff, heat, offsets, cfg)
    assert len(out["cup_bboxes_px"]) == 3
    ious = box_iou(out["cup_bboxes_px"], boxes)
    assert (ious.max(0) >= 0.9).all(), ious
    # pixel agreement of the grouping, up to a permutation of the ids
    perm = ious.argmax(1)
    mapped = np.where(out["cup_instance"] >= 0, perm[np.clip(out["cup_instance"], 0, None)], -1)
    agree = (mapped == inst)[inst >= 0].mean()
    assert agree >= 0.97, agree


def test_offsets_point_at_each_cups_own_centre():
    cfg = AffordanceNetConfig()
    _, inst, _ = synthetic_labels(TOUCHING)
    _, offsets, weight = instance_targets(inst, cfg)
    half = inst[::2, ::2]
    for k in range(3):
        yy, xx = np.nonzero(inst == k)
        gy, gx = np.nonzero(half == k)
        votes_x = gx * 2 + offsets[0, gy, gx]
        votes_y = gy * 2 + offsets[1, gy, gx]
        assert np.allclose(votes_x, xx.mean(), atol=1e-4) and np.allclose(votes_y, yy.mean(), atol=1e-4)


def test_no_cup_pixels_means_no_boxes():
    cfg = AffordanceNetConfig()
    aff = np.zeros((H, W), np.uint8)
    heat = np.zeros((H // 2, W // 2), np.float32)
    heat[30, 40] = 0.9  # a peak with no cup pixels to group: still no box
    out = decode_outputs(aff, heat, np.zeros((2, H // 2, W // 2), np.float32), cfg)
    assert out["cup_bboxes_px"].shape == (0, 4) and out["scores"].shape == (0,)
    assert (out["cup_instance"] == -1).all()


def test_low_peaks_are_not_cups():
    cfg = AffordanceNetConfig(center_threshold=0.5)
    heat = np.zeros((H // 2, W // 2), np.float32)
    heat[10, 10], heat[40, 60] = 0.49, 0.8
    centers, scores = find_centers(heat, cfg)
    assert len(centers) == 1 and scores[0] == pytest.approx(0.8)
    assert centers[0] == pytest.approx([60 * 2 + 0.5, 40 * 2 + 0.5])


def test_assign_to_cups_maps_predictions_to_true_cup_indices():
    gt = np.array([[-1, -1, -1, -1], [0, 0, 9, 9], [30, 30, 39, 39]])  # cup 0 unseen
    pred = np.array([[31, 30, 40, 39], [0, 0, 9, 9], [1, 1, 9, 9], [70, 70, 80, 80]])
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    assert assign_to_cups(pred, scores, gt).tolist() == [2, 1, -1, -1]
    assert assign_to_cups(np.zeros((0, 4)), np.zeros(0), gt).shape == (0,)


def test_a_plateau_is_one_cup_not_two():
    """Equal neighbouring heatmap values (bfloat16 rounding) must not split a cup."""
    cfg = AffordanceNetConfig()
    heat = np.zeros((H // 2, W // 2), np.float32)
    heat[20, 30] = heat[20, 31] = heat[21, 30] = 0.875
    heat[20, 50] = 0.625  # a second cup farther than the NMS window
    centers, scores = find_centers(heat, cfg)
    assert len(centers) == 2 and scores.tolist() == [0.875, 0.625]


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "make, match",
    [
        (lambda rgb, d: (rgb[:-2], d[:-2]), "expects 160x120"),
        (lambda rgb, d: (rgb.astype(np.float32), d), "uint8"),
        (lambda rgb, d: (rgb[..., :2].copy(), d), "3 colour channels"),
        (lambda rgb, d: (np.concatenate([rgb, rgb[..., :1]], -1), d), "3 colour channels"),
        (lambda rgb, d: (rgb[..., 0].copy(), d), "3 colour channels"),
        (lambda rgb, d: (np.zeros_like(rgb), d), "all black"),
        (lambda rgb, d: (np.full_like(rgb, 128), d), "flat colour"),
        (lambda rgb, d: (rgb, None), "uses depth"),
        (lambda rgb, d: (rgb, (d * 1000).astype(np.uint16)), "float metres"),
        (lambda rgb, d: (rgb, np.where(d > 1, np.nan, d).astype(np.float32)), "NaN"),
        (lambda rgb, d: (rgb, d[:, :-1].copy()), "does not match"),
        (lambda rgb, d: (rgb, -d), "negative"),
    ],
)
def test_bad_frames_raise_clear_errors(model, make, match):
    rgb, depth, *_ = _frame()
    bad_rgb, bad_depth = make(rgb, depth)
    with pytest.raises(ValueError, match=match):
        model.predict(bad_rgb, bad_depth)


def test_non_array_input_is_a_type_error(model):
    with pytest.raises(TypeError, match="numpy array"):
        model.predict([[0, 1, 2]], None)


def test_predict_takes_one_frame(model):
    rgb, depth, *_ = _frame()
    with pytest.raises(ValueError, match="one frame"):
        model.predict(np.stack([rgb, rgb]), np.stack([depth, depth]))


# ---------------------------------------------------------------- files
def test_save_load_round_trip_is_exact(model, tmp_path):
    model.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["model_type"] == "teleop-intent/affordance-net"
    loaded = AffordanceNet.from_pretrained(tmp_path)
    rgb, depth, *_ = _frame(3)
    a, b = model.predict(rgb, depth), loaded.predict(rgb, depth)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    with torch.no_grad():
        x = model.make_input(rgb, depth)
        assert torch.equal(model(x)["semantic_logits"], loaded(x)["semantic_logits"])


def test_wrong_checkpoints_are_refused(model, tmp_path):
    with pytest.raises(CheckpointNotFound, match="does not exist"):  # (a FileNotFoundError too)
        AffordanceNet.from_pretrained(tmp_path / "nope")
    model.save_pretrained(tmp_path / "ok")

    # an IEN (or anything else) checkpoint: other model_type
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"model_type": "teleop-intent/ien", "hidden": 8}))
    (other / "model.safetensors").write_bytes((tmp_path / "ok" / "model.safetensors").read_bytes())
    with pytest.raises(ValueError, match="not an affordance-net checkpoint"):
        AffordanceNet.from_pretrained(other)

    # missing weights file
    (tmp_path / "noweights").mkdir()
    (tmp_path / "noweights" / "config.json").write_text((tmp_path / "ok" / "config.json").read_text())
    with pytest.raises(FileNotFoundError, match="affordance checkpoint .*noweights: missing model.safetensors"):
        AffordanceNet.from_pretrained(tmp_path / "noweights")

    # garbage weights and garbage JSON
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text((tmp_path / "ok" / "config.json").read_text())
    (bad / "model.safetensors").write_bytes(b"\x00not a safetensors file at all")
    with pytest.raises(ValueError, match="safetensors"):
        AffordanceNet.from_pretrained(bad)
    (bad / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        AffordanceNet.from_pretrained(bad)

    # config and weights of different architectures
    mismatch = tmp_path / "mismatch"
    mismatch.mkdir()
    cfg = json.loads((tmp_path / "ok" / "config.json").read_text())
    cfg["encoder_widths"] = [8, 16, 32, 48]
    (mismatch / "config.json").write_text(json.dumps(cfg))
    (mismatch / "model.safetensors").write_bytes((tmp_path / "ok" / "model.safetensors").read_bytes())
    with pytest.raises(ValueError, match="shape"):
        AffordanceNet.from_pretrained(mismatch)

    # unknown config field
    cfg = json.loads((tmp_path / "ok" / "config.json").read_text())
    cfg["mystery"] = 1
    (mismatch / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="unknown fields"):
        AffordanceNet.from_pretrained(mismatch)

    # NaN weights and missing tensors
    state = load_file(str(tmp_path / "ok" / "model.safetensors"))
    nan = tmp_path / "nan"
    nan.mkdir()
    (nan / "config.json").write_text((tmp_path / "ok" / "config.json").read_text())
    state_nan = dict(state)
    state_nan["sem_full.weight"] = torch.full_like(state["sem_full.weight"], float("nan"))
    save_file(state_nan, str(nan / "model.safetensors"))
    with pytest.raises(ValueError, match="NaN"):
        AffordanceNet.from_pretrained(nan)
    state_missing = {k: v for k, v in state.items() if not k.startswith("offset_head")}
    save_file(state_missing, str(nan / "model.safetensors"))
    with pytest.raises(ValueError, match="missing"):
        AffordanceNet.from_pretrained(nan)


def test_config_validation():
    with pytest.raises(ValueError, match="encoder_widths"):
        AffordanceNet(AffordanceNetConfig(encoder_widths=[16, 32]))
    with pytest.raises(ValueError, match="center_threshold"):
        AffordanceNetConfig(center_threshold=1.5).validate()
    with pytest.raises(ValueError, match="odd"):
        AffordanceNetConfig(center_nms_px=4).validate()


# ---------------------------------------------------------------- learning
def test_a_few_steps_of_training_fit_synthetic_cups():
    """The losses and heads are wired so that gradient descent learns: on a fixed set of
    synthetic frames, 60 steps must cut the loss and find the cups."""
    torch.manual_seed(0)
    cfg = AffordanceNetConfig(encoder_widths=[8, 16, 24, 32], decoder_width=16, full_res_width=4)
    net = AffordanceNet(cfg)
    layouts = [[(40, 30, 1), (100, 40, -1)], [(30, 50, -1), (80, 20, 1), (130, 45, 1)],
               [(60, 35, 1), (86, 44, -1)], [(120, 30, -1), (45, 55, 1)]]
    frames = [_frame(i, cups) for i, cups in enumerate(layouts)]
    rgb = np.stack([f[0] for f in frames])
    depth = np.stack([f[1] for f in frames])
    targets = [instance_targets(f[3], cfg) for f in frames]
    batch = {
        "x": frames_to_tensor(rgb, depth, cfg, net.rgb_mean, net.rgb_std),
        "affordance": torch.from_numpy(np.stack([f[2] for f in frames]).astype(np.int64)),
        "center_heat": torch.from_numpy(np.stack([t[0] for t in targets]))[:, None],
        "offsets_px": torch.from_numpy(np.stack([t[1] for t in targets])),
        "offset_weight": torch.from_numpy(np.stack([t[2] for t in targets]))[:, None],
    }
    weights = torch.tensor([1.0, 3.0, 2.0, 5.0])
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        loss = affordance_loss(net(batch["x"]), batch, cfg, weights)["loss"]
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first
    net.eval()
    out = net.predict(rgb[0], depth[0])
    assert (out["affordance"] == frames[0][2]).mean() > 0.9
