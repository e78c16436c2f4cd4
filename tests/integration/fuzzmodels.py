"""Two quick models with a parameter of every type, for the fuzzer (hosted by path; this folder is on PYTHONPATH)."""

from __future__ import annotations

import numpy as np

from loom import Blob, ValueType
from loom.function import func_model


def probe(length: float = 10.0, count: int = 2, flag: bool = False, label: str = "x", mode: str = "a",
          points: np.ndarray | None = None, curve: np.ndarray | None = None,
          note: Blob | None = None) -> tuple[float, float, str]:
    """An area (mm * m, in m**2), a total and a summary of every input."""
    points = np.zeros((3, 2)) if points is None else points
    curve = np.zeros(1) if curve is None else curve
    area = length * 1e-3 * (1.0 + float(np.abs(points).sum()))
    total = count + float(np.sum(curve)) + (1.0 if flag else 0.0)
    size = 0 if note is None else note.size_bytes
    return area, total, f"{label}/{mode}/{size}"


Probe = (func_model(probe, name="Probe")
         .input("length", unit="mm", minimum=0.0, maximum=1000.0)
         .input("count", type=ValueType.INTEGER, minimum=1, maximum=100)
         .input("flag", type=ValueType.BOOLEAN)
         .input("label", type=ValueType.TEXT)
         .input("mode", type=ValueType.CHOICE, choices=("a", "b", "c"))
         .input("points", type=ValueType.ARRAY, unit="m", shape=(3, 2), default=np.zeros((3, 2)),
                minimum=-10.0, maximum=10.0)
         .input("curve", type=ValueType.ARRAY, shape=(-1,), default=np.zeros(1))
         .input("note", type=ValueType.BLOB, media_type="text/plain", default=Blob("text/plain", b""))
         .output("area", unit="m**2")
         .output("total")
         .output("summary", type=ValueType.TEXT)
         .build())


def sink(area_cm: float = 0.0, scaled: float = 0.0, gain: float = 1.0) -> float:
    """What reaches it, weighed."""
    return gain * (area_cm + scaled)


Sink = (func_model(sink, name="Sink")
        .input("area_cm", unit="cm**2")
        .input("scaled")
        .input("gain", minimum=-100.0, maximum=100.0)
        .output("result")
        .build())
