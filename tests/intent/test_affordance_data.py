"""Affordance dataset: seeds, splits, rendering, caching, augmentation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from intent.affordance_data import (
    SPLITS,
    AffordanceDataConfig,
    augment_example,
    load_dataset,
    load_or_render,
    render_dataset,
    save_dataset,
    scene_config,
    scene_seed,
)
from tests.helpers import synthetic_depth, synthetic_labels, synthetic_rgb


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10**6), st.integers(0, 10**5), st.integers(0, 10**6), st.integers(0, 10**5),
       st.sampled_from(sorted(SPLITS)), st.sampled_from(sorted(SPLITS)))
def test_scene_seeds_of_different_splits_never_collide(seed_a, i_a, seed_b, i_b, split_a, split_b):
    if split_a != split_b:
        assert scene_seed(split_a, seed_a, i_a) != scene_seed(split_b, seed_b, i_b)


def test_hard_split_uses_the_heldout_texture_family():
    assert scene_config(AffordanceDataConfig(split="hard"), 2).texture_family == "heldout"
    assert scene_config(AffordanceDataConfig(split="val"), 3).texture_family == "train"
    assert scene_config(AffordanceDataConfig(split="train"), 3).max_distractors == 3


@pytest.fixture(scope="module")
def small_split():
    cfg = AffordanceDataConfig(scenes=4, seed=5, split="val", p_empty_table=0.0)
    return cfg, render_dataset(cfg, progress=False)


def test_rendered_split_has_consistent_labels(small_split):
    cfg, data = small_split
    assert data["rgb"].shape == (4, 120, 160, 3) and data["rgb"].dtype == np.uint8
    assert data["cup_bboxes_px"].shape == (4, 3, 4)
    for i in range(4):
        inst, aff = data["cup_instance"][i], data["affordance"][i]
        assert ((inst >= 0) == (aff > 0)).all()
        n = int(data["n_cups"][i])
        assert n in (2, 3)
        for k in range(n):
            box = data["cup_bboxes_px"][i, k]
            ys, xs = np.nonzero(inst == k)
            if len(xs):
                assert list(box) == [xs.min(), ys.min(), xs.max(), ys.max()]
        assert (data["cup_bboxes_px"][i, n:] == -1).all()
        assert data["scene_seed"][i] == scene_seed("val", 5, i)


def test_rendering_is_deterministic_and_cache_round_trips(small_split, tmp_path):
    cfg, data = small_split
    again = load_or_render(cfg, tmp_path, progress=False)  # renders and writes the cache
    for k in data:
        assert np.array_equal(data[k], again[k]), k
    cached = load_or_render(cfg, tmp_path, progress=False)  # reads it back
    for k in data:
        assert np.array_equal(data[k], cached[k]), k


def test_empty_table_scenes_have_no_cups(tmp_path):
    cfg = AffordanceDataConfig(scenes=2, seed=1, split="train", p_empty_table=1.0, max_distractors=0)
    data = render_dataset(cfg, progress=False)
    assert (data["n_cups"] == 0).all()
    assert (data["affordance"] == 0).all() and (data["cup_bboxes_px"] == -1).all()


def test_load_dataset_refuses_foreign_files(small_split, tmp_path):
    cfg, data = small_split
    path = tmp_path / "d.npz"
    save_dataset(path, data, cfg)
    with pytest.raises(ValueError, match="different config"):
        load_dataset(path, AffordanceDataConfig(scenes=4, seed=6, split="val", p_empty_table=0.0))
    np.savez(tmp_path / "other.npz", rgb=np.zeros((1, 2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="missing arrays"):
        load_dataset(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a readable"):
        load_dataset(tmp_path / "junk.npz")
    bad = dict(data)
    bad["affordance"] = data["affordance"].astype(np.int32)
    save_dataset(tmp_path / "bad.npz", bad, cfg)
    with pytest.raises(ValueError, match="affordance"):
        load_dataset(tmp_path / "bad.npz")


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_augmentation_keeps_labels_consistent(seed):
    aff, inst, _ = synthetic_labels([(40, 30, 1), (68, 40, -1), (120, 20, 1)])
    rng = np.random.default_rng(seed)
    rgb = synthetic_rgb(aff, inst, rng)
    depth_mm = (synthetic_depth(inst) * 1000).astype(np.uint16)
    rgb2, depth2, aff2, inst2 = augment_example(rgb, depth_mm, aff, inst, rng)
    assert rgb2.shape == rgb.shape and rgb2.dtype == np.uint8
    assert depth2.dtype == np.uint16 and aff2.dtype == np.uint8 and inst2.dtype == np.int16
    assert ((inst2 >= 0) == (aff2 > 0)).all()  # the same warp moved both label maps
    assert set(np.unique(inst2)) <= {-1, 0, 1, 2}
    assert set(np.unique(aff2)) <= {0, 1, 2, 3}
    # every cup pixel kept its affordance/instance pairing (handle pixels stay handle of a cup)
    for k in np.unique(inst2[inst2 >= 0]):
        assert set(np.unique(aff2[inst2 == k])) <= set(np.unique(aff[inst == k]))
    # cups stay nearer than the background in depth
    if (inst2 >= 0).any() and (inst2 < 0).any():
        assert np.median(depth2[inst2 >= 0]) < np.median(depth2[inst2 < 0])
