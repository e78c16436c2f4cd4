"""The door demo: scale the B-pillar by 1.4 and watch it reach every model.

    make demo            (or: .venv/bin/python scripts/demo.py [--keep])

1. starts the door project with ``loom up`` (form, glass, cost and ergonomics each in
   their own process, and the solver), on a fresh journal in out/demo/state;
2. runs ``scenarios/b_pillar.yaml`` with ``loom run``: the baseline, then
   ``form.b_pillar_scale = 1.4`` propagated as one revision, with its expectations;
3. writes what people would rather look at into out/demo/: the door before and
   after (PNG), the graph of models (PNG), the door surface (STEP, GLB, STL) and the
   glass subsystem (STEP, STL) of both revisions;
4. evolves the door: ``loom evolve serve``, a session over examples/door/genes.yaml (the
   styling handles and the free lattice nodes) at rate 2.5 with a fixed seed, and its
   generation 0 as a 3 x 3 contact sheet, out/demo/evolution_sheet.png;
5. starts the evolution service and ``loom web``, takes screenshots of its three pages
   (out/demo/web_*.png) and prints its address;
6. prints a table of what changed, and stops the project (``--keep`` leaves it up, and ``loom web``).

Everything goes through the ``loom`` command and the client SDK, as a user's own
script would.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "demo"
PROJECT = ROOT / "examples" / "door" / "project.yaml"
SCENARIO = ROOT / "scenarios" / "b_pillar.yaml"
GENES = ROOT / "examples" / "door" / "genes.yaml"
#: The demo's evolution session: its seed and rate (tests/unit/test_evolution_designers.py checks this sheet's
#: thumbnails differ visibly).
EVOLUTION_SEED, EVOLUTION_RATE = 2, 2.5
FILES = {  # parameter -> file name stem
    "form.surface_step": "door_surface.step",
    "form.mesh_glb": "door_surface.glb",
    "form.mesh_stl": "door_surface.stl",
    "glass.glass_step": "glass_subsystem.step",
    "glass.glass_stl": "glass_subsystem.stl",
}
SHOWN = ["form.b_pillar_height", "form.glass_radius", "glass.pane_height", "glass.pane_mass", "glass.travel",
         "glass.available_travel", "glass.clearance", "glass.fits_in_door", "glass.regulator_load",
         "cost.regulator", "cost.unit_cost", "ergonomics.head_clearance_ingress_95m",
         "ergonomics.head_clearance_egress_5f", "ergonomics.b_pillar_obscuration"]


def loom(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    print(f"$ loom {' '.join(args)}", flush=True)
    proc = subprocess.run([sys.executable, "-m", "loom", *args], cwd=ROOT, text=True)
    if check and proc.returncode != 0:
        raise SystemExit(f"demo: `loom {' '.join(args)}` failed with exit code {proc.returncode}")
    return proc


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--keep", action="store_true", help="leave the project running afterwards")
    args = parser.parse_args()
    from rich.console import Console
    from rich.table import Table

    from loom.client import SolverClient
    from loom.cli._up import read_run_file
    from loom.models.form import render_before_after
    from loom.paths import split_path
    from loom.values import describe

    console = Console()
    loom("down", check=False)
    shutil.rmtree(OUT, ignore_errors=True)
    OUT.mkdir(parents=True)
    loom("up", str(PROJECT), "--state-dir", str(OUT / "state"))
    try:
        scenario = loom("run", str(SCENARIO), check=False)
        loom("graph", "-o", str(OUT / "graph.png"))
        address = read_run_file(ROOT / ".loom")["solver"]
        with SolverClient(address) as client:
            head = client.head()
            before = client.get(["form", "glass"], revision=1, blob_data=True)
            after = client.get(["form", "glass"], revision=head, blob_data=True)
            form_before = {split_path(k).name: v for k, v in before.items() if split_path(k).model == "form"}
            form_after = {split_path(k).name: v for k, v in after.items() if split_path(k).model == "form"}
            render_before_after(form_before, form_after, OUT / "door_before_after.png",
                                labels=("revision 1: baseline", f"revision {head}: B-pillar × 1.4"),
                                title="The door before and after the B-pillar change")
            for path, name in FILES.items():
                stem, ext = name.rsplit(".", 1)
                (OUT / f"{stem}_before.{ext}").write_bytes(before[path].data)
                (OUT / f"{stem}_after.{ext}").write_bytes(after[path].data)
            shown_before, shown_after = client.get(SHOWN, revision=1), client.get(SHOWN)
            units = {p: client.describe().spec(p).unit for p in SHOWN}
        loom("evolve", "serve", "--state-dir", str(OUT / "evolution"))
        try:
            loom("evolve", "start", str(GENES), "--seed", str(EVOLUTION_SEED), "--rate", str(EVOLUTION_RATE))
            loom("evolve", "sheet", "-o", str(OUT / "evolution_sheet.png"))
        finally:
            loom("evolve", "stop", check=False)
        table = Table(title=f"the B-pillar change, revision 1 → {head}", title_justify="left")
        for col in ("parameter", "before", "after"):
            table.add_column(col)
        for p in SHOWN:
            table.add_row(p, describe(shown_before[p], units[p]), describe(shown_after[p], units[p]))
        console.print(table)
        import demo_web  # the workbench in the browser: `loom web`, screenshots of its pages (docs/web.md)

        url = demo_web.run(ROOT, OUT, keep=args.keep, console=console)
        console.print(f"pictures and CAD files in {OUT.relative_to(ROOT)}/:")
        for f in sorted(OUT.iterdir()):
            if f.is_file():
                console.print(f"  {f.name:32s} {f.stat().st_size / 1024:8.1f} kB")
        console.print(f"the workbench in the browser: {url}" + ("" if args.keep else
                      " (stopped with the project; `scripts/demo.py --keep` leaves both up)"))
    finally:
        if not args.keep:
            loom("down", check=False)
    return scenario.returncode


if __name__ == "__main__":
    sys.exit(main())
