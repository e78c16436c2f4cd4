"""The door project through real services: a full B-pillar propagation, and a journal replayed.

    .venv/bin/python benchmarks/bench_door.py [--quick]

1. **A full B-pillar propagation, warm** — every process running and CadQuery loaded,
   a B-pillar scale the glass cache has not seen (so form, glass, cost and
   ergonomics all really compute), through ``loom up``'s services.  Floor, in the
   same run: the same four models evaluated in this process in the same order with
   the same inputs (no gRPC, no solver, no journal).  The ratio is what the network
   and the solver add to the models' own work.
2. **A 50-step journal replayed against the CAD cache, against the same journal
   cold** — a journal of 50 propagations over a handful of distinct designs (as a
   designer going back and forth), replayed on a freshly started project (cold:
   empty glass cache) and then again on the same project (warm: every glass
   build is a cache hit).  The ratio is warm / cold.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ROOT / "examples" / "door" / "project.yaml"


def loom(run_dir: Path, *args: str) -> str:
    env = {**os.environ, "LOOM_RUN_DIR": str(run_dir)}
    proc = subprocess.run([sys.executable, "-m", "loom", *args], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bench_door: loom {' '.join(args)} failed: {proc.stderr}")
    return proc.stdout


def up(base: Path, name: str):  # noqa: ANN201
    from loom.client import SolverClient

    run_dir = base / name / ".loom"
    info = json.loads(loom(run_dir, "up", str(PROJECT), "--state-dir", str(base / name / "state"), "--json"))
    return run_dir, SolverClient(info["solver"], timeout=600)


def in_process_chain():  # noqa: ANN201
    """The four door models in this process, and a function running them in order on a B-pillar scale."""
    from loom.paths import split_path
    from loom.project import bind, load_project
    from loom.services.model_host import instantiate

    project = load_project(PROJECT)
    models = {n: instantiate(d.run, d.options) for n, d in project.models.items()}
    bound = bind(project, {n: m.interface for n, m in models.items()})
    order = [m for stage in bound.graph.schedule(set(models)) for unit in stage for m in unit]

    def run(scale: float) -> None:
        values: dict[str, object] = {}
        for name in order:
            model = models[name]
            inputs = {s.name: s.default for s in model.interface.inputs}
            if name == "form":
                inputs["b_pillar_scale"] = scale
            for conn in bound.connections:
                if conn.target.startswith(f"{name}."):
                    inputs[split_path(conn.target).name] = conn.compute(values)
            for out, value in model.evaluate(inputs).items():
                values[f"{name}.{out}"] = value

    return run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds, a 12-step journal")
    args = parser.parse_args()
    rounds = 3 if args.quick else 8
    steps = 12 if args.quick else 50
    rng = random.Random(7)
    from loom.cli._show import table
    from loom.replay import replay_journal

    with tempfile.TemporaryDirectory(prefix="loom-bench-door-") as tmp:
        base = Path(tmp)
        chain = in_process_chain()
        chain(1.0)  # imports CadQuery in this process too
        run_dir, client = up(base, "a")
        try:
            scales = [1.0 + 0.013 * (k + 1) for k in range(2 * rounds)]  # unseen by every cache
            floor, full = [], []
            for k in range(rounds):
                t = time.perf_counter()
                chain(scales[2 * k])
                floor.append(time.perf_counter() - t)
                t = time.perf_counter()
                client.propagate({"form.b_pillar_scale": scales[2 * k + 1]})
                full.append(time.perf_counter() - t)
            designs = [(round(rng.uniform(0.9, 1.45), 3), round(rng.uniform(3.5, 5.5), 2)) for _ in range(6)]
            for _ in range(steps):
                scale, thickness = rng.choice(designs)
                client.propagate({"form.b_pillar_scale": scale, "glass.thickness": thickness})
            journal = base / "a" / "state" / "journal.sqlite3"
        finally:
            client.close()
            loom(run_dir, "down")
        run_dir, client = up(base, "b")
        try:
            t = time.perf_counter()
            cold_report = replay_journal(journal, client)
            cold = time.perf_counter() - t
            client.revert(1)  # back where the journal started; the glass replicas keep their caches
            t = time.perf_counter()
            warm_report = replay_journal(journal, client)
            warm = time.perf_counter() - t
        finally:
            client.close()
            loom(run_dir, "down")
    f, p = statistics.median(floor), statistics.median(full)
    table("door benchmarks (medians; 2-core machine)", ["case", "time", "ratio", "floor"], [
        ["full B-pillar propagation, warm processes, unseen design", f"{p * 1000:.0f} ms", f"{p / f:.2f}×",
         f"in-process chain {f * 1000:.0f} ms"],
        [f"replay of a {cold_report['replayed']}-step journal, warm CAD cache", f"{warm:.2f} s",
         f"{warm / cold:.2f}×", f"same journal cold {cold:.2f} s"],
    ])
    differ = len(cold_report["differences"]) + len(warm_report["differences"])
    print(f"replays reproduced the journal: {differ} values differ")
    return 0 if differ == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
