"""STEP exports depend only on their geometry."""

from __future__ import annotations

from loom.models._step import STEP_TIMESTAMP, deterministic_step

HEADER = (b"ISO-10303-21;\nHEADER;\nFILE_NAME('Open CASCADE Shape Model','%s',('Author'),(\n"
          b"    'Open CASCADE'),'Open CASCADE STEP processor 7.9','Open CASCADE 7.9','Unknown');\nENDSEC;\nDATA;\n"
          b"#7 = PRODUCT('Open CASCADE STEP translator 7.9 %d','Open CASCADE STEP translator 7.9 %d','',(#8));\n"
          b"#9 = NEXT_ASSEMBLY_USAGE_OCCURRENCE('%d','','',#1,#2,$);\nENDSEC;\n")


def step(stamp: bytes, counter: int, occurrence: int) -> bytes:
    return HEADER % (stamp, counter, counter, occurrence)


def test_the_time_stamp_product_counter_and_occurrence_ids_are_fixed():
    a = deterministic_step(step(b"2026-12-12T10:00:00", 3, 17), product="door")
    b = deterministic_step(step(b"2026-12-13T11:11:11", 9, 42), product="door")
    assert a == b
    assert f"'{STEP_TIMESTAMP}'".encode() in a
    assert b"PRODUCT('door','door'" in a and b"NEXT_ASSEMBLY_USAGE_OCCURRENCE('1'" in a
    other = deterministic_step(step(b"2026-12-12T10:00:00", 3, 17).replace(b"Open CASCADE STEP translator 7.9 3",
                                                                             b"left behind 2"), product="door")
    assert other == a  # whatever name another export of the process left for OCC to use


def test_the_door_surface_step_is_the_same_from_two_processes():
    import subprocess
    import sys

    code = ("import sys; from loom.models.form import DoorForm; m = DoorForm(); "
            "sys.stdout.buffer.write(m.evaluate({s.name: s.default for s in m.interface.inputs})['surface_step'].data)")
    first, second = (subprocess.run([sys.executable, "-c", code], capture_output=True, check=True).stdout
                     for _ in range(2))
    assert first == second and first.startswith(b"ISO-10303-21;")
