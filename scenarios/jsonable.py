"""JSON of results that hold NumPy numbers, arrays and paths (a leaf module)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def json_default(o):
    """``json.dumps(..., default=json_default)``: NumPy scalars and arrays as numbers and lists, paths as strings."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")
