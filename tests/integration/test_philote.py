"""The Philote bridge against philote-mdo and OpenMDAO: real processes, and the two implementations meet only on the wire.

OpenMDAO and philote-mdo run in .venv-interop (``make interop-venv``; tests/interop/requirements.txt), since
philote-mdo pins grpcio and protobuf below Loom's: tests/interop/om_sellar.py is OpenMDAO's side,
tests/interop/pm_serve.py serves philote-mdo's disciplines.  Loom's side is `loom philote serve` and `loom up`.
"""

from __future__ import annotations

import json
import math
import os
import re
import select
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from loom.models.sellar import SOLUTION

from .conftest import EXAMPLES, ROOT, cli_env

pytestmark = pytest.mark.integration

INTEROP = ROOT / "tests" / "interop"
INTEROP_PYTHON = ROOT / ".venv-interop" / "bin" / "python"
READY = re.compile(r"on (127\.0\.0\.1:\d+)")


@pytest.fixture(scope="module")
def interop_python() -> str:
    if not INTEROP_PYTHON.exists():
        pytest.skip("the interop venv is missing: `make interop-venv` (make test makes it)")
    return str(INTEROP_PYTHON)


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator:
    """``spawn(argv)`` starts a server and returns (process, address) once it prints its readiness line."""
    started: list[subprocess.Popen] = []

    def start(argv: list[str], run_dir: Path | None = None, timeout: float = 60.0) -> tuple[subprocess.Popen, str]:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=cli_env(run_dir or tmp_path / ".loom"), cwd=tmp_path)
        started.append(proc)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            ready, _, _ = select.select([proc.stdout], [], [], deadline - time.monotonic())
            if not ready:
                break
            line = proc.stdout.readline()
            if not line:
                break
            found = READY.search(line)
            if found:
                return proc, found.group(1)
        proc.kill()
        raise AssertionError(f"{argv} did not get ready: {proc.stderr.read()}")

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for stream in (proc.stdout, proc.stderr):
            stream.close()


def loom_serve(*args: str) -> list[str]:
    return [sys.executable, "-m", "loom", "philote", "serve", *args]


def openmdao(python: str, *args: str, stdin: str = "") -> dict:
    """OpenMDAO's side, in the interop venv; no reports written (OPENMDAO_REPORTS=0), in a folder of its own."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="loom-openmdao-") as folder:
        proc = subprocess.run([python, str(INTEROP / "om_sellar.py"), *args], capture_output=True, text=True,
                              input=stdin, timeout=600, cwd=folder, env={**os.environ, "OPENMDAO_REPORTS": "0"})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def sellar_fixed_point(z1: float, z2: float, x: float) -> tuple[float, float]:
    """The coupled Sellar solution by a scalar root: y1 = z1² + z2 + x − 0.2·(√y1 + z1 + z2)."""
    y1 = brentq(lambda y: z1 ** 2 + z2 + x - 0.2 * (math.sqrt(y) + z1 + z2) - y, 1e-9, 1e3, xtol=1e-15, rtol=1e-15)
    return y1, math.sqrt(y1) + z1 + z2


# -- §1: Loom models as Philote disciplines ---------------------------------------------------------------------

def test_sellar_disciplines_served_through_philote_solved_by_openmdao_nlbgs(interop_python, spawn):
    _, d1 = spawn(loom_serve("loom.models.sellar:SellarDis1"))
    _, d2 = spawn(loom_serve("loom.models.sellar:SellarDis2"))
    result = openmdao(interop_python, "mda", d1, d2)
    y1, y2 = sellar_fixed_point(5.0, 2.0, 1.0)
    assert result["y1"] == pytest.approx(SOLUTION["y1"], abs=1e-8)
    assert result["y2"] == pytest.approx(SOLUTION["y2"], abs=1e-8)
    assert result["y1"] == pytest.approx(y1, abs=1e-10) and result["y2"] == pytest.approx(y2, abs=1e-10)
    assert result["iterations"] > 1  # a real coupled iteration, over the wire


@pytest.mark.parametrize("model, mode", [("ScaledExact", None), ("Scaled", None), ("ScaledExact", "doubled")])
def test_partials_of_a_served_model_match_openmdaos_check(interop_python, spawn, model, mode):
    _, address = spawn(loom_serve(f"philote_models:{model}"))
    values = {"x": [0.5, 1.5, -2.0], "k": 3.0, **({"mode": mode} if mode else {})}
    result = openmdao(interop_python, "partials", address, json.dumps(values))
    # mode is a discrete input: OpenMDAO leaves it unset (None on the wire: the default, plain) or sends the text
    x, k, c = np.array(values["x"]), values["k"], 2.0 if mode == "doubled" else 1.0
    assert np.allclose(result["outputs"]["y"], c * k * x, atol=1e-12)
    assert result["outputs"]["s"] == pytest.approx([x @ x])
    expected = {"y,x": c * k * np.eye(3), "y,k": c * x.reshape(3, 1), "s,x": (2 * x).reshape(1, 3)}
    assert set(expected) <= set(result)
    for key, jac in expected.items():
        assert np.allclose(result[key]["given"], jac, atol=1e-6), key  # what Loom's server gives
        assert np.allclose(result[key]["fd"], jac, atol=1e-5), key  # OpenMDAO's own differences agree


def test_a_unit_without_an_openmdao_equivalent_is_refused_naming_the_variable(tmp_path):
    proc = subprocess.run(loom_serve("loom.models.cost:DoorGlassCost"), capture_output=True, text=True,
                          env=cli_env(tmp_path / ".loom"), timeout=120)
    assert proc.returncode == 1
    assert "cost.glass_price: unit 'EUR/kg': EUR has no OpenMDAO equivalent" in proc.stderr
    assert proc.stdout == ""  # never got ready


@pytest.mark.parametrize("args, says", [
    ((), "give a MODEL to serve, or --project"),
    (("loom.models.sellar:SellarDis1", "--project"), "give a MODEL to serve, or --project"),
    (("loom.models.sellar:SellarDis1", "--host", "0.0.0.0"), "refusing to serve on 0.0.0.0"),
    (("loom.models.sellar:SellarDis1", "--options", "[1]"), "--options: a JSON object"),
    (("loom.models.sellar:SellarDis1", "--options", "{nope"), "--options: not JSON"),
    (("loom.models.sellar:Nothing",), "module loom.models.sellar has no Nothing"),
    (("d1",), "give the project file with --file"),
    (("d9", "--file", str(EXAMPLES / "sellar" / "project.yaml")), "no model d9"),
    (("loom.models.sellar:SellarDis1", "--inputs", "d1.x"), "--inputs, --outputs and --commit go with --project"),
    (("--project", "--file", "p.yaml", "--inputs", "a.b", "--outputs", "c.d"), "--file and --options go with a MODEL"),
    (("--project", "--inputs", "a=design.x,a=design.z1", "--outputs", "obj.f"), "--inputs: a named twice"),
    (("--project", "--inputs", "design.x", "--outputs", ""), "--outputs: name at least one parameter"),
    (("--project", "--inputs", "1x=design.x", "--outputs", "obj.f"), "'1x' is not a valid Philote variable name"),
])
def test_serve_checks_its_command_line(capsys, args, says):
    from loom.cli import main

    assert main(["philote", "serve", *args]) == 1
    assert says in capsys.readouterr().err


def test_a_model_of_a_project_file_is_served_by_its_name(interop_python, spawn):
    sellar = str(EXAMPLES / "sellar" / "project.yaml")
    _, d1 = spawn(loom_serve("d1", "--file", sellar))
    _, d2 = spawn(loom_serve("d2", "--file", sellar))
    result = openmdao(interop_python, "mda", d1, d2)
    assert result["y1"] == pytest.approx(SOLUTION["y1"], abs=1e-8)


# -- §2: the whole network as one discipline -------------------------------------------------------------------

def test_slsqp_over_the_loom_sellar_network_served_as_one_discipline(interop_python, spawn, up):
    run = up(EXAMPLES / "sellar" / "project.yaml")
    head = run.client.head()
    _, address = spawn(loom_serve("--project", "--inputs", "z1=design.z1,z2=design.z2,x=design.x",
                                  "--outputs", "f=obj.f,g1=obj.g1,g2=obj.g2", "--fd-step", "1e-5"),
                       run_dir=run.run_dir)
    result = openmdao(interop_python, "optimize", address)
    assert result["success"]
    # The published optimum (Sellar et al. 1996; OpenMDAO's documentation): f = 3.18339395 at z = (1.9776, 0), x = 0.
    assert result["f"] == pytest.approx(3.18339395, abs=1e-4)
    assert result["z1"] == pytest.approx(1.9776, abs=1e-4)
    assert result["z2"] == pytest.approx(0.0, abs=1e-4)
    assert result["x"] == pytest.approx(0.0, abs=1e-4)
    assert result["g1"] == pytest.approx(0.0, abs=1e-6)  # y1 = 3.16: the active constraint
    assert run.client.head() == head  # every evaluation was a dry run


def test_project_serve_commits_when_asked(interop_python, spawn, up):
    run = up(EXAMPLES / "sellar" / "project.yaml")
    head = run.client.head()
    _, address = spawn(loom_serve("--project", "--inputs", "design.z1,design.z2,design.x", "--outputs",
                                  "d1.y1,d2.y2", "--commit"), run_dir=run.run_dir)
    result = openmdao(interop_python, "evaluate", address,
                      json.dumps({"design__z1": 5.0, "design__z2": 2.0, "design__x": 2.0}))
    y1, y2 = sellar_fixed_point(5.0, 2.0, 2.0)
    assert result["d1__y1"] == pytest.approx([y1], abs=1e-8) and result["d2__y2"] == pytest.approx([y2], abs=1e-8)
    values = run.client.get(["design.x", "d1.y1", "d2.y2"])
    assert values["design.x"] == 2.0
    assert values["d1.y1"] == pytest.approx(y1, abs=1e-8) and values["d2.y2"] == pytest.approx(y2, abs=1e-8)
    assert run.client.head() == head + 1  # the one evaluation, committed


def test_project_serve_refuses_paths_that_are_not_free_inputs_or_outputs(up):
    run = up(EXAMPLES / "sellar" / "project.yaml")
    proc = run.loom("philote", "serve", "--project", "--inputs", "d1.y2,obj.f,design.q,design.x",
                    "--outputs", "design.z1,obj.f")
    assert proc.returncode == 1 and proc.stdout == ""
    for says in ("cannot serve project sellar as a Philote discipline", "d1.y2: driven by a connection",
                 "obj.f: an output; --inputs takes free inputs", "design.q: no such parameter in project sellar",
                 "design.z1: an input; --outputs takes outputs"):
        assert says in proc.stderr, (says, proc.stderr)
    assert "design.x:" not in proc.stderr  # a free input: fine


# -- §3 and §5: a Philote discipline as a Loom model -------------------------------------------------------------

def _philote_project(tmp_path: Path, address: str, name: str = "para") -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(f"name: {name}\nmodels:\n  p: {{philote: \"{address}\"}}\n"
                    f"  area: {{run: \"philote_models:Area\"}}\n"
                    "connections:\n  - area.f <- p.f_xy\n")
    return path


def test_philote_mdos_paraboloid_as_a_loom_model_propagated_by_loom_set(interop_python, spawn, up, tmp_path):
    _, address = spawn([interop_python, str(INTEROP / "pm_serve.py"), "paraboloid"])
    run = up(_philote_project(tmp_path, address))
    info = run.client.describe()
    p = info.models["p"]
    assert {s.name: s.unit for s in p.parameters} == {"x": "meter", "y": "meter", "f_xy": "meter**2"}
    proc = run.loom("set", "p.x=150 cm", "p.y=-0.5", check=True)
    x, y = 1.5, -0.5
    f = (x - 3.0) ** 2 + x * y + (y + 4.0) ** 2 - 3.0  # philote_mdo.examples.Paraboloid
    values = run.client.get(["p.f_xy", "area.f", "area.f_cm2"])
    assert values["p.f_xy"] == pytest.approx(f, abs=1e-12)
    assert values["area.f_cm2"] == pytest.approx(f * 1e4, rel=1e-12)  # m**2 -> cm**2 on the connection
    assert "committed revision" in proc.stdout


def test_a_failed_philote_compute_fails_the_propagation_by_name(interop_python, spawn, up, tmp_path):
    _, address = spawn([interop_python, str(INTEROP / "pm_serve.py"), "picky"])
    run = up(_philote_project(tmp_path, address, "picky"))
    head = run.client.head()
    proc = run.loom("set", "p.x=-1")
    assert proc.returncode == 1
    assert "p: Philote ComputeFunction at" in proc.stderr and "x = -1.0 is negative" in proc.stderr
    assert run.client.head() == head  # nothing committed
    assert run.loom("set", "p.x=2").returncode == 0  # and the model still works


def test_a_philote_unit_without_a_loom_equivalent_fails_the_start_naming_the_variable(interop_python, spawn, tmp_path):
    _, address = spawn([interop_python, str(INTEROP / "pm_serve.py"), "furlong"])
    project = tmp_path / "furlong.yaml"
    project.write_text(f"name: furlong\nmodels:\n  f: {{philote: \"{address}\"}}\n")
    run_dir = tmp_path / "run" / ".loom"
    run_dir.parent.mkdir()
    proc = subprocess.run([sys.executable, "-m", "loom", "up", str(project), "--state-dir", str(tmp_path / "state")],
                          capture_output=True, text=True, env=cli_env(run_dir), timeout=300, cwd=tmp_path)
    try:
        assert proc.returncode == 1
        assert "input d: unit 'furlong': furlong has no Loom equivalent" in proc.stderr + _logs(run_dir)
    finally:
        subprocess.run([sys.executable, "-m", "loom", "down"], capture_output=True, env=cli_env(run_dir), timeout=120)


def _logs(run_dir: Path) -> str:
    return "\n".join(p.read_text(errors="replace") for p in run_dir.glob("**/*.log"))


# -- the unit table, against OpenMDAO's own unit library ---------------------------------------------------------

def test_every_unit_of_the_table_converts_as_openmdao_converts_it(interop_python):
    from loom.adapters.philote.units import TABLE, from_openmdao, to_openmdao
    from loom.units import conversion, registry

    om = openmdao(interop_python, "units", stdin=json.dumps(sorted(set(TABLE.values()) | {"W/(m**2*degK)"})))
    for pint_name, om_name in TABLE.items():
        base = str(registry.Quantity(1.0, pint_name).to_base_units().units)
        conv = conversion(pint_name, base)
        factor, offset = om[om_name]["factor"], om[om_name]["offset"]
        # OpenMDAO rounds some constants to 9 digits (slug 14.5939029, lbf 4.44822162, hp 745.7)
        assert conv.scale == pytest.approx(factor, rel=1e-6), (pint_name, om_name)
        assert conv.offset == pytest.approx(offset * factor, abs=1e-9), (pint_name, om_name)
        assert to_openmdao(pint_name) == om_name
        if re.fullmatch(r"\w+", om_name):
            assert conversion(from_openmdao(om_name), pint_name).is_identity
    composed = to_openmdao("W/(m**2*K)")
    assert composed == "W/(m**2*degK)" and om[composed]["factor"] == pytest.approx(1.0)

