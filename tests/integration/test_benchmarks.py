"""Every benchmark still runs: each one's smoke run (``--quick``), as ``make bench --quick`` starts it.

Nothing here looks at a figure (speed is the benchmarks' business, never a test's); what it catches is a
benchmark that no longer runs — an import moved, a spec read in an old form, a flag gone — which was found
twice only by hand before.  Each run must exit 0, print no traceback, and report against its floor, as
every benchmark does (benchmarks/README.md).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from run_all import BENCHMARKS  # noqa: E402


def test_the_list_is_every_benchmark_there_is():
    assert sorted(BENCHMARKS) == sorted(p.name for p in (ROOT / "benchmarks").glob("bench_*.py"))


@pytest.fixture
def short_tmp():
    """A temporary folder of a short path: Chromium's socket in it must fit a Unix socket's 108 bytes."""
    path = tempfile.mkdtemp(prefix="lb-", dir="/tmp")
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.mark.parametrize("name", BENCHMARKS)
def test_each_benchmark_runs_its_smoke_run_to_a_figure_against_its_floor(name, short_tmp):
    env = {**os.environ, "TMPDIR": short_tmp}  # what it starts leaves nothing behind in /tmp
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), "--quick"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{name} --quick exited {proc.returncode}:\n{out[-4000:]}"
    assert "Traceback" not in out, out[-4000:]
    assert "floor" in proc.stdout, f"{name} reported no figure against a floor:\n{proc.stdout[-2000:]}"
