"""Benchmark: generations of door variants through the evolution service, against floors of the same run.

Run: ``.venv/bin/python benchmarks/bench_evolution.py [--rounds N] [--check-rounds N]``

Starts the door project (``loom up``), the evolution service in its own process
and the trivial echo servicer of ``_common.py``, all on loopback.

- A generation with phenotypes and meshes: MutateGeneration then
  ExpressVariants(PHENOTYPE_VIEW_FULL) — eight new variants plus the origin as nine
  sampled surfaces (DoorForm.sample_variants) and nine GLBs.  Floor: a bare gRPC
  unary round trip (echo).  Goal (issue 12) with the shipped spec ≤ 20 ms.
- A generation with verdicts: CheckVariants of a new generation — eight dry-run
  propagations through form, glass, cost and ergonomics, concurrently
  (the origin's verdict carries over).  Floor: one dry run of one variant through
  the same SolverClient, asking for the verdicts' outputs as the service does.  Goal
  (issue 12) with the shipped spec ≤ 0.5 s.

Both are measured with the lattice genes alone (the shipped spec less its bone
gene) and with examples/door/genes.yaml as shipped (styling handles, free lattice
nodes and the B-pillar bone: every variant then has its own bone scale).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import yaml

from _common import PYTHON, ROOT, Children, fmt_spread, median, time_calls

GENES = ROOT / "examples" / "door" / "genes.yaml"
PROJECT = ROOT / "examples" / "door" / "project.yaml"


#: The goals of issue 12, with the shipped spec: a generation with its nine meshes, and its verdicts (s).
GOAL_PHENOTYPES, GOAL_VERDICTS = 0.020, 0.5
#: The shipped spec's verdicts (all of them outputs, as are its constraints' paths): what CheckVariants asks
#: each dry run for.
VERDICTS = yaml.safe_load(GENES.read_text())["verdicts"]


def lattice_only() -> str:
    data = yaml.safe_load(GENES.read_text())
    data["genes"] = [g for g in data["genes"] if not str(g.get("path", "")).startswith("form.b_pillar_scale")]
    data["name"] = "door-lattice-only"
    return yaml.safe_dump(data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=60, help="rounds of the phenotype case")
    parser.add_argument("--check-rounds", type=int, default=6, help="rounds of the verdict case")
    parser.add_argument("--quick", action="store_true", help="5 and 2 rounds: a smoke run (benchmarks/run_all.py)")
    args = parser.parse_args()
    if args.quick:
        args.rounds, args.check_rounds = 5, 2

    import grpc

    from _common import ECHO_METHOD
    from loom.client import SolverClient
    from loom.services.evolution import EvolutionClient

    children = Children()
    run_dir = children.dir / ".loom"
    env = children.env() | {"LOOM_RUN_DIR": str(run_dir)}
    up = subprocess.run([PYTHON, "-m", "loom", "up", str(PROJECT), "--state-dir", str(children.dir / "state"),
                         "--json"], capture_output=True, text=True, env=env, cwd=str(children.dir))
    if up.returncode != 0:
        sys.exit(f"bench_evolution: loom up failed: {up.stderr}")
    solver_address = json.loads(up.stdout)["solver"]
    try:
        (echo_port,) = children.echo(1)
        pf = children.port_file("evolution")
        proc, log = children.spawn([PYTHON, "-m", "loom.services.evolution", "--solver", solver_address,
                                    "--state-dir", str(children.dir / "evolution"), "--port", "0", "--port-file",
                                    str(pf), "--log-level", "WARNING"], "evolution")
        evo = EvolutionClient(f"127.0.0.1:{children.wait_port(pf, proc, log)}")
        solver = SolverClient(solver_address)

        with grpc.insecure_channel(f"127.0.0.1:{echo_port}") as ch:
            ping = ch.unary_unary(ECHO_METHOD)
            for _ in range(200):
                ping(b"x")
            rows: list[tuple[str, list[float], float]] = []
            for label, text in (("lattice genes only", lattice_only()), ("genes.yaml as shipped", GENES.read_text())):
                sid = evo.start(text, spec_name=label, seed=1, rate=1.0).session.session_id

                def generation() -> None:
                    evo.mutate(sid)  # noqa: B023
                    evo.express(sid, artifacts=True)  # noqa: B023

                for _ in range(3):
                    generation()
                gen, floor = [], []
                for _ in range(args.rounds):  # interleaved, so both see the same machine
                    floor += time_calls(lambda: ping(b"x"), 5)
                    gen += time_calls(generation, 1)
                rows.append((f"phenotypes + 9 GLBs, {label}", gen, median(floor)))

            one_dry_run_floor: list[float] = []
            for label, text in (("lattice genes only", lattice_only()), ("genes.yaml as shipped", GENES.read_text())):
                sid = evo.start(text, spec_name=label, seed=2, rate=1.0).session.session_id
                evo.check(sid)  # warm: the glass model's first build, the caches
                checks, floors = [], []
                for _ in range(args.check_rounds):
                    evo.mutate(sid)
                    values = _values_of_variant(evo, sid)
                    floors += time_calls(lambda: solver.propagate(values, dry_run=True, outputs=VERDICTS), 1)  # noqa: B023
                    checks += time_calls(lambda: evo.check(sid), 1)  # noqa: B023
                one_dry_run_floor += floors
                rows.append((f"verdicts, 9 dry runs, {label}", checks, median(floors)))
        print(f"floors: gRPC echo round trip {median(floor) * 1e3:.2f} ms; one dry run "
              f"{median(one_dry_run_floor) * 1e3:.0f} ms")
        print(f"{'case':58s} {'median':>10s} {'spread (ms)':>22s} {'x floor':>8s}  goal")
        for name, xs, fl in rows:
            goal = ""
            if "as shipped" in name:
                limit = GOAL_PHENOTYPES if name.startswith("phenotypes") else GOAL_VERDICTS
                goal = f"<= {limit * 1e3:g} ms: {'met' if median(xs) <= limit else 'NOT met'}"
            print(f"{name:58s} {median(xs) * 1e3:8.1f} ms {fmt_spread(xs):>22s} {median(xs) / fl:8.1f}  {goal}")
        evo.close()
        solver.close()
    finally:
        children.stop()
        subprocess.run([PYTHON, "-m", "loom", "down"], capture_output=True, env=env, cwd=str(children.dir))


def _values_of_variant(evo, sid: str) -> dict:  # noqa: ANN001
    from loom.codec import from_proto

    phenotype = evo.express(sid, artifacts=False).phenotypes[1]
    return {p.path: from_proto(p.value) for p in phenotype.values}


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"({time.perf_counter() - t0:.0f} s)")
