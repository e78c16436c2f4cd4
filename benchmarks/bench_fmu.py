"""An FMU as a Loom model: the cost of one evaluation, against fmpy simulating the same FMU itself.

    .venv/bin/python benchmarks/bench_fmu.py [--quick]

The FMUs are the tests' (tests/integration/fmus.py), built here: the first-order lag as an FMI 2.0
co-simulation FMU (pythonfmu: Python steps) and as an FMI 3.0 FMU (C) by co-simulation and by model
exchange (fmpy's CVode), each simulated 0 to 3 s in steps of 10 ms (300 communication steps).

- **Floor**: ``fmpy.simulate_fmu`` on the extracted FMU with its model description read once -- what a
  user of fmpy writes: a fresh instance per simulation, the outputs recorded at every step.
- **Loom**: ``FmuModel.evaluate`` (the model host's call): one instance reset between evaluations, nothing
  recorded, the outputs read once at the end.
- **Loom, fresh**: the same with a new instance every evaluation (what reuse saves).

Rounds interleave the three; medians and spreads of per-call times are printed, and each case's ratio
to the floor of the same round.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "integration"))

import fmpy  # noqa: E402

from _common import median, spread, time_calls  # noqa: E402
from fmus import build_lag, build_lag3  # noqa: E402
from loom.adapters.fmu import FmuModel  # noqa: E402

LAG = {"tau": 2.0, "gain": 1.5, "y0": 0.0, "frozen": False, "tag": "lag", "u": 1.5}
LAG3 = {"tau": 2.0, "gain": 1.5, "y0": 0.0, "u": 1.5, "mode": "normal"}


def case(name: str, fmu: Path, inputs: dict, interface: str, rounds: int, calls: int) -> None:
    model = FmuModel(fmu=str(fmu), stop_time=3.0, step_size=0.01, interface=interface)
    fmi_type = model.fmi_type
    md = fmpy.read_model_description(str(fmu))
    unzipdir = fmpy.extract(str(fmu))
    start = {v.fmi_name: v.to_fmi(inputs[v.name]) for v in model.variables if v.is_input}

    def floor():
        fmpy.simulate_fmu(unzipdir, model_description=md, fmi_type=fmi_type, start_time=0.0, stop_time=3.0,
                          step_size=0.01, output_interval=0.01, start_values=start)

    def fresh():
        model._free()  # noqa: SLF001 - the benchmark's own comparison
        model.evaluate(inputs)

    floor(), model.evaluate(inputs), fresh()  # warm
    rows = {"floor": [], "loom": [], "fresh": []}
    for _ in range(rounds):
        rows["floor"] += time_calls(floor, calls)
        rows["loom"] += time_calls(lambda: model.evaluate(inputs), calls)
        rows["fresh"] += time_calls(fresh, calls)
    f = median(rows["floor"])
    print(f"{name}:")
    for key, label in (("floor", "fmpy.simulate_fmu (floor)"), ("loom", "FmuModel.evaluate"),
                       ("fresh", "FmuModel.evaluate, fresh instance")):
        lo, hi = spread(rows[key])
        print(f"  {label:36s} {median(rows[key]) * 1e3:8.2f} ms  [{lo * 1e3:.2f}-{hi * 1e3:.2f}]  "
              f"{median(rows[key]) / f:5.2f}x floor")
    model.close()


def main() -> int:
    quick = "--quick" in sys.argv[1:]
    rounds, calls = (2, 3) if quick else (5, 10)
    with tempfile.TemporaryDirectory() as tmp:
        lag = build_lag(Path(tmp) / "fmi2")
        lag3 = build_lag3(Path(tmp) / "fmi3")
        print(f"\n{rounds} rounds x {calls} calls, 300 steps each; median ms per call [min-max]")
        case("FMI 2.0 co-simulation (pythonfmu, Python steps)", lag, LAG, "co-simulation", rounds, calls)
        case("FMI 3.0 co-simulation (C)", lag3, LAG3, "co-simulation", rounds, calls)
        case("FMI 3.0 model exchange (C, fmpy's CVode)", lag3, LAG3, "model-exchange", rounds, calls)
    return 0


if __name__ == "__main__":
    sys.exit(main())
