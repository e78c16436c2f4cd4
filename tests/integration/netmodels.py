"""Models for the namespace tests (tests/integration/test_network.py), hosted by path."""

from __future__ import annotations

import logging
import time

from loom.function import func_model

log = logging.getLogger("netmodels")


def stall(x: float = 1.0, seconds: float = 0.0) -> float:
    """y = 2 x, after ``seconds``; says in the host's log when it starts, so a test can cut the link meanwhile."""
    log.info("evaluating x=%g for %g s", x, seconds)
    time.sleep(seconds)
    return 2.0 * x


Stall = (func_model(stall, name="Stall").input("x", unit="m").input("seconds", unit="s", minimum=0)
         .output("y", unit="m").build())
