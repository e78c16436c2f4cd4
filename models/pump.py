"""A pump on a pipe: a coupled loop with units, conversions and an expression.

The pump's head falls with the flow through it (its curve), the pipe's flow rises
with the head across it (its system curve); the operating point is where they
meet.  Each side works in the units its datasheet uses — the pump in litres per
minute and metres of head, the pipe in cubic metres per hour and feet — and the
project converts between them on the connections.  A leak of 2 % between pipe
and pump is written as an expression (``pump.flow = pipe.flow * 0.98``).

Pump curve  H = H0 − a·Qp²          (H in m, Qp in L/min)
Pipe curve  Q = √((H − Hs) / k)     (H in m from ft, Q in m³/h)

With Qp = 0.98·Q the loop is linear in H, so the operating point has a closed
form, :func:`operating_point`, which the tests compare with the solver.
"""

from __future__ import annotations

import math

from loom import AnalysisError
from loom.function import func_model

FT = 0.3048  # m per ft
LPM_PER_M3H = 1000.0 / 60.0
LEAK = 0.98


def pump_curve(flow: float = 0.0, shutoff_head: float = 40.0, curve: float = 3.75e-5) -> float:
    """Head in m at a flow in L/min: H = H0 − a·Q²."""
    head = shutoff_head - curve * flow ** 2
    if head <= 0:
        raise AnalysisError("pump", f"flow {flow:.1f} L/min is beyond the pump curve (head {head:.2f} m ≤ 0)")
    return head


def system_curve(head: float = 1.0, static_head: float = 5.0, resistance: float = 0.0125) -> float:
    """Flow in m³/h for a head in ft: Q = √((H − Hs)/k), H in m."""
    h = head * FT
    if h <= static_head:
        return 0.0
    return math.sqrt((h - static_head) / resistance)


def operating_point(shutoff_head: float = 40.0, curve: float = 3.75e-5, static_head: float = 5.0,
                    resistance: float = 0.0125) -> tuple[float, float]:
    """(head in m, pipe flow in m³/h) where the curves meet, in closed form."""
    c = curve * (LEAK * LPM_PER_M3H) ** 2 / resistance  # dH_pump/dH_pipe, dimensionless
    head = (shutoff_head + c * static_head) / (1.0 + c)
    return head, math.sqrt((head - static_head) / resistance)


Pump = (func_model(pump_curve, name="Pump", description="A centrifugal pump: head from flow.")
        .input("flow", unit="L/min", minimum=0, description="flow through the pump")
        .input("shutoff_head", unit="m", minimum=0, description="head at zero flow, H0")
        .input("curve", unit="m/(L/min)**2", minimum=0, description="curve coefficient a")
        .output("head", unit="m", description="head the pump delivers")
        .build())

Pipe = (func_model(system_curve, name="Pipe", description="A pipe system: flow from head.")
        .input("head", unit="ft", minimum=0, default=3.28, description="head across the system")
        .input("static_head", unit="m", minimum=0, description="static lift Hs")
        .input("resistance", unit="m/(m**3/h)**2", minimum=1e-9, description="friction coefficient k")
        .output("flow", unit="m**3/h", description="flow through the pipe")
        .build())
