"""Procedural textures (numpy only) for cups, table and floor.

Two disjoint families: ``"train"`` (stripes, checker, value noise) and ``"heldout"`` (dots,
waves, marble-like veins, with a different palette rule) so that an affordance network can
be evaluated on textures it has never seen.
"""

from __future__ import annotations

import colorsys
import hashlib
import tempfile
from pathlib import Path

import cv2
import numpy as np

TEXTURE_FAMILIES = ("train", "heldout")
_PATTERNS = {"train": ("stripes", "checker", "noise", "plain"), "heldout": ("dots", "waves", "marble")}


def random_color(rng: np.random.Generator, family: str = "train") -> np.ndarray:
    """A saturated-ish RGB colour in [0, 1]; the held-out family draws from other hue bands."""
    if family == "train":
        hue = rng.uniform(0.0, 1.0)
    else:
        hue = (rng.choice([0.08, 0.42, 0.75]) + rng.uniform(-0.05, 0.05)) % 1.0
    sat = rng.uniform(0.35, 0.95)
    val = rng.uniform(0.45, 0.98)
    return np.array(colorsys.hsv_to_rgb(hue, sat, val))


def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    grid = rng.uniform(0, 1, (cells, cells)).astype(np.float32)
    return cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)


def make_texture(rng: np.random.Generator, base_rgb: np.ndarray, family: str = "train", size: int = 64) -> np.ndarray:
    """A (size, size, 3) uint8 texture around ``base_rgb`` in the given family."""
    if family not in _PATTERNS:
        raise ValueError(f"unknown texture family {family!r}; one of {TEXTURE_FAMILIES}")
    pattern = _PATTERNS[family][int(rng.integers(len(_PATTERNS[family])))]
    second = np.clip(base_rgb * rng.uniform(0.4, 0.8) + rng.uniform(0, 0.3, 3), 0, 1)
    u, v = np.meshgrid(np.linspace(0, 1, size, endpoint=False), np.linspace(0, 1, size, endpoint=False))
    if pattern == "plain":
        w = np.zeros_like(u)
    elif pattern == "stripes":
        freq = rng.integers(2, 8)
        angle = rng.uniform(0, np.pi)
        w = (np.sin(2 * np.pi * freq * (u * np.cos(angle) + v * np.sin(angle))) > 0).astype(float)
    elif pattern == "checker":
        n = rng.integers(2, 8)
        w = ((np.floor(u * n) + np.floor(v * n)) % 2).astype(float)
    elif pattern == "noise":
        w = _value_noise(rng, size, int(rng.integers(3, 9)))
    elif pattern == "dots":
        n = rng.integers(3, 7)
        r = rng.uniform(0.15, 0.35)
        w = ((((u * n) % 1 - 0.5) ** 2 + ((v * n) % 1 - 0.5) ** 2) < r * r).astype(float)
    elif pattern == "waves":
        f1, f2 = rng.integers(1, 5, 2)
        w = 0.5 + 0.5 * np.sin(2 * np.pi * (f1 * u + 0.3 * np.sin(2 * np.pi * f2 * v)))
    else:  # marble
        n = _value_noise(rng, size, 4)
        w = 0.5 + 0.5 * np.sin(2 * np.pi * (3 * u + 4 * n))
    img = (1 - w[..., None]) * base_rgb + w[..., None] * second
    img = img * (1 + rng.normal(0, 0.03, img.shape))  # slight grain
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def texture_file(img: np.ndarray) -> Path:
    """Write a texture to a content-addressed PNG in the temp dir (PyBullet loads files)."""
    digest = hashlib.sha1(img.tobytes() + str(img.shape).encode()).hexdigest()[:20]
    path = Path(tempfile.gettempdir()) / "teleop-intent-textures" / f"{digest}.png"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{digest}.{np.random.SeedSequence().entropy % 10**9}.png")
        cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        tmp.replace(path)
    return path
