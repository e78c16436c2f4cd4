"""Models with array and blob outputs for the CLI's tests (hosted by path; this folder is on PYTHONPATH)."""

from __future__ import annotations

import numpy as np

from loom import Blob, ValueType
from loom.function import func_model


def profile(width: float = 1.0, steps: int = 4) -> tuple[np.ndarray, Blob]:
    """A polyline of ``steps`` points across ``width`` (m), and the same as CSV text."""
    xs = np.linspace(0.0, width, steps)
    points = np.stack([xs, 0.1 * xs ** 2], axis=1)
    text = "\n".join(f"{x:.6f},{y:.6f}" for x, y in points).encode()
    return points, Blob("text/csv", text)


Profile = (func_model(profile, name="Profile").input("width", unit="m", minimum=0.1)
           .input("steps", type=ValueType.INTEGER, minimum=2, maximum=50)
           .output("points", type=ValueType.ARRAY, unit="m", shape=(-1, 2))
           .output("csv", type=ValueType.BLOB, media_type="text/csv").build())
