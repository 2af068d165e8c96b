"""The shipped IEN checkpoints other than the default (scenarios.pickup's depth-ao, which the
pickup tests run): each loads, streams frames of its modality, and its files agree with its name."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from intent.ien import IEN
from intent.streaming import StreamingEstimator
from tests.helpers import make_trial

CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
DEFAULT = "depth-ao"  # scenarios.pickup.DEFAULT_IEN
NON_DEFAULT = ("depth-o", "rgb-ao", "rgb-hand-ao", "rgb-hand-o")


def _ien_dirs() -> set[str]:
    out = set()
    for d in CHECKPOINTS.iterdir():
        cfg = d / "config.json"
        if cfg.is_file() and json.loads(cfg.read_text()).get("model_type") == "teleop-intent/ien":
            out.add(d.name)
    return out


def test_the_four_non_default_checkpoints_are_all_the_shipped_ones_but_the_default():
    assert _ien_dirs() == {DEFAULT, *NON_DEFAULT}
    defaults = {m.group(1) for f in (CHECKPOINTS.parent / "scenarios").glob("*.py")
                for m in re.finditer(r'DEFAULT_IEN\s*=.*"checkpoints"\s*/\s*"([^"]+)"', f.read_text())}
    assert defaults == {DEFAULT}


def _name(case: str) -> tuple[str, str]:
    modality, scene = case.rsplit("-", 1)
    return modality, scene


@pytest.mark.parametrize("case", NON_DEFAULT)
def test_files_agree_with_the_name(case):
    """config.json, metrics.json (intent.evaluate), training.json (intent.train) and the
    scene-only baseline all say the modality and scene type the folder's name says."""
    d = CHECKPOINTS / case
    modality, scene = _name(case)
    config = json.loads((d / "config.json").read_text())
    assert (config["modality"], config["scene"]) == (modality, scene)
    metrics = json.loads((d / "metrics.json").read_text())
    assert metrics["case"] == case and metrics["checkpoint"] == f"checkpoints/{case}"
    assert (metrics["model_config"]["modality"], metrics["model_config"]["scene"]) == (modality, scene)
    assert metrics["model_config"] == {k: v for k, v in config.items() if k != "model_type"}
    assert metrics["n_trials"] > 0 and set(metrics["th_target"]) == {"0.6", "0.8"}
    for th in ("0.6", "0.8"):
        f = metrics["th_target"][th]["f"]
        assert len(f) == len(metrics["frames"]) and all(0.0 <= v <= 1.0 for v in f)
    training = json.loads((d / "training.json").read_text())["train_config"]
    assert (training["modality"], training["scene"]) == (modality, scene)
    assert json.loads((d / "scene_baseline.json").read_text())["scene"] == scene
    assert f"--modality {modality} --scene {scene} " in (d / "command.sh").read_text()


@pytest.mark.parametrize("case", NON_DEFAULT)
def test_loads_and_streams_frames_of_its_modality(case):
    torch.manual_seed(0)
    model = IEN.from_pretrained(CHECKPOINTS / case)
    modality, scene = _name(case)
    assert (model.config.input.modality, model.config.input.scene) == (modality, scene) and not model.training
    t = make_trial(7, n_frames=3, n_cups=3)  # a hand blob reaching for one of three cups
    frames = t["hand_depth_mm"] if modality == "depth" else t["hand_rgb"]
    assert frames.dtype == (np.uint16 if modality == "depth" else np.uint8)
    assert frames.shape[1:] == ((60, 80) if modality == "depth" else (60, 80, 3))
    est = StreamingEstimator(model)
    est.reset(affordance=t["affordance"], cup_bboxes_px=t["cup_bboxes_px"])
    heatmaps = []
    for k, frame in enumerate(frames):
        hm = est.step(frame, t["hand_mask"][k] if modality == "rgb-hand" else None)
        assert hm.shape == (120, 160) and hm.dtype == np.float32
        assert np.isfinite(hm).all() and (hm >= 0).all()
        assert float(hm.sum()) == pytest.approx(1.0, abs=1e-4)
        p = est.probabilities(hm)
        assert p.shape == (3,) and np.isfinite(p).all() and ((p >= 0) & (p <= 1)).all()
        assert float(p.sum()) == pytest.approx(1.0, abs=1e-6)
        heatmaps.append(hm)
    assert est.n_frames == len(frames)
    assert not np.allclose(heatmaps[0], heatmaps[-1])  # the frames move the estimate
    # reset starts over: the same frames give the same first heatmap
    est.reset(affordance=t["affordance"], cup_bboxes_px=t["cup_bboxes_px"])
    np.testing.assert_array_equal(est.step(frames[0], t["hand_mask"][0] if modality == "rgb-hand" else None),
                                  heatmaps[0])


@pytest.mark.parametrize("case", (DEFAULT, *NON_DEFAULT))
def test_saved_again_it_writes_the_same_config_json(case, tmp_path):
    """IENConfig is in groups; its config.json stays flat, the same keys in the same order."""
    IEN.from_pretrained(CHECKPOINTS / case).save_pretrained(tmp_path / case)
    assert (tmp_path / case / "config.json").read_bytes() == (CHECKPOINTS / case / "config.json").read_bytes()
