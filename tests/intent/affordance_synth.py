"""Synthetic robot-camera label images (no renderer) for the AffordanceNet tests."""

from __future__ import annotations

import cv2
import numpy as np

H, W = 120, 160


def draw_cup(affordance: np.ndarray, instance: np.ndarray, index: int, cx: int, top: int,
             width: int = 26, height: int = 34, handle_side: int = 1) -> None:
    """A front-ish view of a mug: wrap-grasp body, contain ellipse on top, handle ring."""
    x0, x1 = cx - width // 2, cx + width // 2
    body = np.zeros_like(affordance, np.uint8)
    cv2.rectangle(body, (x0, top + 4), (x1, top + height), 1, -1)
    cv2.ellipse(body, (cx, top + height), (width // 2, 4), 0, 0, 180, 1, -1)
    handle = np.zeros_like(body)
    hx = x1 + 4 if handle_side > 0 else x0 - 4
    cv2.ellipse(handle, (hx, top + height // 2), (5, 9), 0, 0, 360, 1, 2)
    contain = np.zeros_like(body)
    cv2.ellipse(contain, (cx, top + 5), (width // 2 - 2, 4), 0, 0, 360, 1, -1)
    for mask, label in ((handle, 3), (body, 2), (contain, 1)):  # later parts cover earlier ones
        m = mask.astype(bool)
        affordance[m] = label
        instance[m] = index


def synthetic_labels(cups: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cups: (cx, top, handle_side) per cup, drawn in order (later ones in front)."""
    affordance = np.zeros((H, W), np.uint8)
    instance = np.full((H, W), -1, np.int16)
    for i, (cx, top, side) in enumerate(cups):
        draw_cup(affordance, instance, i, cx, top, handle_side=side)
    boxes = np.full((len(cups), 4), -1, np.int32)
    for i in range(len(cups)):
        ys, xs = np.nonzero(instance == i)
        if len(xs):
            boxes[i] = [xs.min(), ys.min(), xs.max(), ys.max()]
    return affordance, instance, boxes


def synthetic_rgb(affordance: np.ndarray, instance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour image of the label map: textured background, one colour per cup, darker inside."""
    rgb = np.empty((H, W, 3), np.float32)
    rgb[:] = rng.uniform(40, 200, 3)
    rgb += rng.normal(0, 8, rgb.shape)
    for k in np.unique(instance[instance >= 0]):
        color = rng.uniform(30, 255, 3)
        m = instance == k
        rgb[m] = color
        rgb[m & (affordance == 1)] = color * 0.55
        rgb[m & (affordance == 3)] = color * 0.85
    return np.clip(rgb, 0, 255).astype(np.uint8)


def synthetic_depth(instance: np.ndarray) -> np.ndarray:
    depth = np.full(instance.shape, 1.2, np.float32)
    depth[instance >= 0] = 0.7
    return depth
