"""The Sellar problem: two coupled disciplines with a published solution.

Sellar, Batill and Renaud, "Response surface based, concurrent subspace
optimization for multidisciplinary system design", AIAA 96-0714 (1996); the
form used here is the one in OpenMDAO's documentation (``SellarDis1`` and
``SellarDis2``).  At z = (5, 2) and x = 1 the coupled solution is
y1 = 25.58830237, y2 = 12.05848815 (OpenMDAO's tests assert these digits).
Dimensionless throughout; the project file is ``examples/sellar/project.yaml``.
"""

from __future__ import annotations

import math

from loom.function import func_model

#: The published coupled solution at z = (5, 2), x = 1.
SOLUTION = {"y1": 25.58830237, "y2": 12.05848815}


def discipline1(z1: float = 5.0, z2: float = 2.0, x: float = 1.0, y2: float = 1.0) -> float:
    """y1 = z1² + z2 + x − 0.2·y2."""
    return z1 ** 2 + z2 + x - 0.2 * y2


def discipline2(z1: float = 5.0, z2: float = 2.0, y1: float = 1.0) -> float:
    """y2 = √|y1| + z1 + z2 (OpenMDAO takes |y1| so a stray negative iterate cannot fail)."""
    return math.sqrt(abs(y1)) + z1 + z2


def objective(x: float = 1.0, z2: float = 2.0, y1: float = 1.0, y2: float = 1.0) -> tuple[float, float, float]:
    """f = x² + z2 + y1 + e^(−y2); g1 = 3.16 − y1; g2 = y2 − 24."""
    return x ** 2 + z2 + y1 + math.exp(-y2), 3.16 - y1, y2 - 24.0


def design(z1: float = 5.0, z2: float = 2.0, x: float = 1.0) -> tuple[float, float, float]:
    """The design variables, published once for every discipline."""
    return z1, z2, x


SellarDesign = (func_model(design, name="SellarDesign", description="The Sellar design variables z1, z2, x.")
                .input("z1", minimum=-10, maximum=10).input("z2", minimum=0, maximum=10).input("x", minimum=0, maximum=10)
                .output("z1_out", depends_on=["z1"]).output("z2_out", depends_on=["z2"]).output("x_out", depends_on=["x"])
                .build())

SellarDis1 = (func_model(discipline1, name="SellarDis1", description="Sellar discipline 1: y1 from z, x and y2.")
              .input("z1", minimum=-10, maximum=10, description="global design variable z1")
              .input("z2", minimum=0, maximum=10, description="global design variable z2")
              .input("x", minimum=0, maximum=10, description="local design variable x")
              .input("y2", description="coupling variable from discipline 2")
              .output("y1", description="coupling variable y1")
              .build())

SellarDis2 = (func_model(discipline2, name="SellarDis2", description="Sellar discipline 2: y2 from z and y1.")
              .input("z1", minimum=-10, maximum=10, description="global design variable z1")
              .input("z2", minimum=0, maximum=10, description="global design variable z2")
              .input("y1", description="coupling variable from discipline 1")
              .output("y2", description="coupling variable y2")
              .build())

SellarObjective = (func_model(objective, name="SellarObjective", description="The Sellar objective and constraints.")
                   .input("x").input("z2").input("y1").input("y2")
                   .output("f", description="objective")
                   .output("g1", depends_on=["y1"], description="constraint 3.16 − y1 ≤ 0")
                   .output("g2", depends_on=["y2"], description="constraint y2 − 24 ≤ 0")
                   .build())
