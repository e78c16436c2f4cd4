"""Models for the integration tests, hosted by path (this folder is on PYTHONPATH)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from loom import AnalysisError, Model
from loom.function import func_model


def slow(x: float = 1.0, seconds: float = 0.0) -> float:
    time.sleep(seconds)
    return 2.0 * x


def fragile(x: float = 1.0) -> float:
    if x > 100:
        raise AnalysisError("fragile", f"x = {x:g} is beyond what this model can compute")
    if x < 0:
        raise ZeroDivisionError("negative x")
    return x + 1.0


def grow(x: float = 1.0, gain: float = 0.5) -> float:
    return gain * x + 1.0


def echo(x: float = 1.0) -> float:
    return x


def stuck(x: float = 1.0) -> float:
    """Never returns: an evaluation no SIGTERM can interrupt (its host's stop must not hang on it)."""
    print("stuck: evaluating, and never returning", flush=True)
    threading.Event().wait()
    return x


Slow = (func_model(slow, name="Slow").input("x", unit="m").input("seconds", unit="s", minimum=0)
        .output("y", unit="m").build())
Fragile = func_model(fragile, name="Fragile").input("x", unit="m").output("y", unit="m").build()
Grow = func_model(grow, name="Grow").input("x").input("gain").output("y").build()
Echo = func_model(echo, name="Echo").input("x").output("y").build()
Stuck = func_model(stuck, name="Stuck").input("x").output("y").build()


def whoami(x: float = 0.0, seconds: float = 0.0) -> tuple[float, float]:
    """y = x, and the process id of the replica that computed it."""
    import os

    time.sleep(seconds)
    return x, float(os.getpid())


Who = (func_model(whoami, name="Who").input("x").input("seconds", unit="s", minimum=0)
       .output("y").output("pid").build())


class Versioned(Model):
    """y = gain * x, whose version, gain and output name come from a file read when the host starts:
    a model whose formula is edited between two runs of the same project."""

    def __init__(self, **options) -> None:  # noqa: ANN003
        words = Path(options["file"]).read_text().split()
        self.version, self.gain = words[0], float(words[1])
        self.output = words[2] if len(words) > 2 else "y"
        super().__init__(**options)

    def setup(self) -> None:
        self.add_input("x", default=1.0)
        self.add_output(self.output)

    def evaluate(self, inputs):  # noqa: ANN001, ANN201
        return {self.output: self.gain * inputs["x"]}
