"""Run every benchmark, one after the other (``make bench``); ``--quick`` passes through."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = ["bench_form.py", "bench_solver.py", "bench_door.py", "bench_evolution.py", "bench_journal.py",
              "bench_fmu.py", "bench_glb.py", "bench_web.py", "bench_telemetry.py"]


def main() -> int:
    quick = ["--quick"] if "--quick" in sys.argv[1:] else []
    failed = []
    for name in BENCHMARKS:
        if not (HERE / name).exists():
            continue
        print(f"\n=== {name} {' '.join(quick)}", flush=True)
        if subprocess.run([sys.executable, str(HERE / name), *quick]).returncode != 0:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
