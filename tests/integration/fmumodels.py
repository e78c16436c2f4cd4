"""The Loom model upstream of the tests' FMUs, hosted by path (this folder is on PYTHONPATH)."""

from __future__ import annotations

from loom.function import func_model


def stroke(setpoint: float = 0.0) -> float:
    return setpoint


#: A stroke set in millimetres, connected to an FMU input in metres: the connection converts.
Stroke = (func_model(stroke, name="Stroke").input("setpoint", unit="mm", minimum=-3e6, maximum=3e6)
          .output("position", unit="mm").build())
