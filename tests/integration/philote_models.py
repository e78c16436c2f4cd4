"""Models of the Philote tests (tests/integration/test_philote.py): arrays, a choice, and derivatives of their own."""

from __future__ import annotations

import numpy as np

from loom import Model, ValueType


class Scaled(Model):
    """y = c·k·x and s = Σx² (c = 2 if mode is "doubled", else 1): partials by finite differences."""

    def setup(self) -> None:
        self.add_input("x", type=ValueType.ARRAY, shape=(3,), unit="m", default=np.array([1.0, 2.0, 3.0]))
        self.add_input("k", unit="1/s", default=2.0, minimum=0.0, maximum=10.0)
        self.add_input("mode", type=ValueType.CHOICE, choices=("plain", "doubled"))
        self.add_output("y", type=ValueType.ARRAY, shape=(3,), unit="m/s")
        self.add_output("s", unit="m**2", depends_on=["x"])

    def evaluate(self, inputs):
        c = 2.0 if inputs["mode"] == "doubled" else 1.0
        x = np.asarray(inputs["x"], dtype=float)
        return {"y": c * inputs["k"] * x, "s": float(x @ x)}


class ScaledExact(Scaled):
    """Scaled with its own partials."""

    def compute_partials(self, inputs):
        c = 2.0 if inputs["mode"] == "doubled" else 1.0
        x = np.asarray(inputs["x"], dtype=float)
        return {("y", "x"): c * inputs["k"] * np.eye(3), ("y", "k"): c * x.reshape(3, 1), ("s", "x"): 2 * x}


class Area(Model):
    """An area, passed on in cm² (the tests connect it from an output in m²)."""

    def setup(self) -> None:
        self.add_input("f", unit="cm**2")
        self.add_output("f_cm2", unit="cm**2")

    def evaluate(self, inputs):
        return {"f_cm2": inputs["f"]}
