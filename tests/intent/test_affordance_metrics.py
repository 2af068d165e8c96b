"""Evaluation measures: IoU, Margolin's weighted F-measure, box precision / recall."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from intent.affordance_net import box_iou
from intent.evaluate_affordance import (
    AffordanceMetrics,
    confusion_matrix,
    iou_from_confusion,
    match_boxes,
    weighted_f_measure,
)


def _disc(h=40, w=40, cy=20, cx=20, r=8):
    y, x = np.mgrid[:h, :w]
    return (y - cy) ** 2 + (x - cx) ** 2 <= r * r


def test_iou_from_confusion_known_values():
    gt = np.array([[0, 0, 1, 1], [2, 2, 3, 3]])
    pred = np.array([[0, 1, 1, 1], [2, 0, 3, 0]])
    iou = iou_from_confusion(confusion_matrix(gt, pred))
    # class 0: tp 1, gt 2, pred 3 -> 1/4 ; class 1: tp 2, gt 2, pred 3 -> 2/3
    # class 2: tp 1, gt 2, pred 1 -> 1/2 ; class 3: tp 1, gt 2, pred 1 -> 1/2
    assert iou == pytest.approx([0.25, 2 / 3, 0.5, 0.5])


def test_absent_class_is_nan_not_zero():
    gt = np.zeros((4, 4), np.uint8)
    iou = iou_from_confusion(confusion_matrix(gt, gt))
    assert iou[0] == 1.0 and np.isnan(iou[1:]).all()


def test_weighted_f_measure_perfect_and_empty():
    gt = _disc()
    assert weighted_f_measure(gt.astype(float), gt) == pytest.approx(1.0, abs=1e-9)
    assert weighted_f_measure(np.zeros(gt.shape), gt) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="empty ground truth"):
        weighted_f_measure(gt.astype(float), np.zeros_like(gt))


def test_weighted_f_measure_punishes_far_errors_more_than_near_ones():
    """Margolin's pixel-importance term: a false positive blob far from the object costs more
    than one of the same size touching it."""
    gt = _disc(60, 60, 30, 30, 8)
    near, far = gt.copy(), gt.copy()
    near[30:34, 39:43] = True  # touching the disc
    far[2:6, 2:6] = True  # same 16 px, far away
    assert weighted_f_measure(far.astype(float), gt) < weighted_f_measure(near.astype(float), gt) < 1.0


def test_weighted_f_measure_matches_plain_f_for_interior_misses():
    """A hole inside the object is a false negative; the smoothed error EA only lowers errors
    (min(E, EA)), so F^w is at least the plain F-measure of the same prediction."""
    gt = _disc(60, 60, 30, 30, 12)
    pred = gt.copy()
    pred[28:33, 28:33] = False
    tp = (pred & gt).sum()
    plain_f = 2 * tp / (pred.sum() + gt.sum())
    fw = weighted_f_measure(pred.astype(float), gt)
    assert plain_f - 1e-9 <= fw < 1.0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_weighted_f_measure_is_a_score_in_unit_interval(seed):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(size=(24, 24)) < rng.uniform(0.05, 0.5)
    gt[rng.integers(24), rng.integers(24)] = True
    fg = rng.uniform(size=gt.shape) < 0.3
    q = weighted_f_measure(fg.astype(float), gt)
    assert 0.0 <= q <= 1.0


def test_box_iou_inclusive_pixels():
    a = np.array([[0, 0, 9, 9]])  # 10x10 pixels
    b = np.array([[5, 0, 14, 9], [20, 20, 29, 29]])
    assert box_iou(a, b)[0] == pytest.approx([50 / 150, 0.0])
    assert box_iou(a, a)[0, 0] == 1.0


def test_match_boxes_one_to_one_and_ignores_unseen_cups():
    gt = np.array([[0, 0, 9, 9], [30, 30, 39, 39], [-1, -1, -1, -1]])
    pred = np.array([[0, 0, 9, 9], [1, 0, 10, 9], [30, 30, 40, 40], [60, 60, 70, 70]])
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    assert match_boxes(pred, scores, gt) == 2  # the duplicate of cup 0 is a false positive
    assert match_boxes(np.zeros((0, 4)), np.zeros(0), gt) == 0
    assert match_boxes(pred, scores, gt[2:]) == 0


def test_metrics_accumulator_counts_precision_recall():
    m = AffordanceMetrics()
    gt = np.zeros((20, 20), np.uint8)
    gt[2:8, 2:8] = 2
    pred = {"affordance": gt.copy(), "cup_bboxes_px": np.array([[2, 2, 7, 7], [12, 12, 15, 15]]),
            "scores": np.array([0.9, 0.5], np.float32)}
    m.add(gt, np.array([[2, 2, 7, 7]]), pred, 0.004)
    empty = {"affordance": np.zeros_like(gt), "cup_bboxes_px": np.zeros((0, 4), np.int32),
             "scores": np.zeros(0, np.float32)}
    m.add(np.zeros_like(gt), np.full((2, 4), -1), empty, 0.006)
    s = m.summary()
    assert s["box"] == {"precision": 0.5, "recall": 1.0}
    assert s["iou"]["wrap-grasp"] == 1.0 and np.isnan(s["iou"]["contain"])
    assert s["fw"]["wrap-grasp"] == pytest.approx(1.0)
    assert s["ms_per_frame"] == pytest.approx(5.0)
    assert s["counts"]["empty_table_frames"] == 1 and s["counts"]["empty_table_frames_with_boxes"] == 0
