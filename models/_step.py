"""STEP files that depend only on their geometry.

OCC writes the time of writing into a STEP file's header, and names products and
numbers assembly occurrences after process-wide counters, so the same solid
exported twice, or by two processes, gives different bytes.  Loom compares values
by content (the journal, replay, the CAD cache), so every STEP export goes through
:func:`deterministic_step`, which fixes all three.
"""

from __future__ import annotations

import re

#: The time stamp every exported STEP header carries.
STEP_TIMESTAMP = "1970-01-01T00:00:00"

_STAMP = re.compile(rb"(FILE_NAME\('[^']*',')[^']*(')")
#: Every product entity; OCC names them after a process-wide counter, or after whatever
#: ``write.step.product.name`` another export of the process left behind.
_PRODUCT = re.compile(rb"PRODUCT\('[^']*',\s*'[^']*'")  # OCC may break the line between the two
_OCCURRENCE = re.compile(rb"NEXT_ASSEMBLY_USAGE_OCCURRENCE\('[0-9]+'")


def deterministic_step(step: bytes, *, product: str) -> bytes:
    """``step`` with a fixed time stamp, products named ``product`` (then "product part N" in file order),
    and assembly occurrences renumbered from 1."""
    step = _STAMP.sub(rb"\g<1>" + STEP_TIMESTAMP.encode() + rb"\g<2>", step, count=1)
    parts = iter(range(1 << 30))

    def product_name(_match: re.Match[bytes]) -> bytes:
        k = next(parts)
        name = (product if k == 0 else f"{product} part {k}").encode()
        return b"PRODUCT('" + name + b"','" + name + b"'"

    step = _PRODUCT.sub(product_name, step)
    counter = iter(range(1, 1 << 30))
    return _OCCURRENCE.sub(lambda m: b"NEXT_ASSEMBLY_USAGE_OCCURRENCE('%d'" % next(counter), step)
