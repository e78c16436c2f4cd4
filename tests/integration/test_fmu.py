"""FMUs as Loom models, in real projects: `loom up` hosts each FMU in its own process, `loom set` propagates.

The FMUs are built by the tests (tests/integration/fmus.py): a first-order lag ``tau y' = k u - y`` as an
FMI 2.0 co-simulation FMU (pythonfmu) and as an FMI 3.0 FMU with model exchange and co-simulation (C,
compiled by fmpy's tooling).  Upstream of each, a Loom model sets the stroke in millimetres; the FMU's input
is in metres, so the connection converts.  Every value Loom reports is checked against fmpy simulating the
same FMU directly and against the closed form ``y(T) = k u + (y0 - k u) exp(-T/tau)``.
"""

from __future__ import annotations

import json
import re
import shutil
import zipfile
from pathlib import Path

import fmpy
import pytest

from .conftest import loom
from .fmus import build_lag, build_lag3, lag_closed_form

pytestmark = pytest.mark.integration

STOP, STEP = 3.0, 0.01


@pytest.fixture(scope="module")
def lag(tmp_path_factory) -> Path:
    return build_lag(tmp_path_factory.mktemp("fmi2"))


@pytest.fixture(scope="module")
def lag3(tmp_path_factory) -> Path:
    return build_lag3(tmp_path_factory.mktemp("fmi3"))


def project(folder: Path, models: str, connections: str = "  - plant.u <- stroke.position\n") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "project.yaml"
    path.write_text(f"name: fmu\nmodels:\n  stroke: {{run: fmumodels:Stroke}}\n{models}connections:\n{connections}")
    return path


def fmpy_direct(fmu: Path, *, fmi_type: str = "CoSimulation", **start_values) -> dict:
    """The FMU simulated by fmpy alone, as a user would run it: the last row of its result."""
    result = fmpy.simulate_fmu(str(fmu), fmi_type=fmi_type, start_time=0.0, stop_time=STOP, step_size=STEP,
                               output_interval=STEP, start_values=start_values)
    return {name: result[name][-1] for name in result.dtype.names}


def get(run, *paths: str) -> dict:
    values = json.loads(run.loom("get", *paths, "--json", check=True).stdout)["values"]
    return {path: entry["value"] for path, entry in values.items()}


def test_an_fmi2_cosimulation_fmu_is_a_model_with_a_unit_conversion_on_its_connection(up, tmp_path, lag):
    run = up(project(tmp_path / "p", f"  plant:\n    fmu: {lag}\n    options: {{stop_time: 3 s, step_size: 10 ms}}\n"))

    described = json.loads(run.loom("describe", "plant", "--json", check=True).stdout)
    params = {p["name"]: p for p in described["interface"]["parameters"]}
    assert {n: (p["causality"], p["type"], p["unit"]) for n, p in params.items()} == {
        "tau": ("input", "real", "s"), "gain": ("input", "real", ""), "y0": ("input", "real", "m"),
        "frozen": ("input", "boolean", ""), "tag": ("input", "text", ""), "u": ("input", "real", "m"),
        "y": ("output", "real", "m"), "rate": ("output", "real", "m/s"), "steps": ("output", "integer", ""),
        "label": ("output", "text", "")}
    assert (params["tau"]["minimum"], params["tau"]["maximum"], params["tau"]["default"]) == (0.001, 1000.0, 2.0)

    proc = run.loom("set", "stroke.setpoint=1500", "plant.tag=door", check=True)  # 1500 mm
    assert "● committed revision 2" in proc.stdout
    got = get(run, "plant.u", "plant.y", "plant.rate", "plant.steps", "plant.label")
    assert got["plant.u"] == pytest.approx(1.5, rel=1e-15)  # mm -> m on the connection
    direct = fmpy_direct(lag, u=got["plant.u"], tag="door")
    assert got["plant.y"] == direct["y"] and got["plant.rate"] == direct["rate"]
    assert got["plant.steps"] == round(STOP / STEP) == direct["steps"]
    assert got["plant.label"] == "DOOR"
    assert got["plant.y"] == pytest.approx(lag_closed_form(1.5, t=STOP), rel=1e-12)
    assert got["plant.rate"] == pytest.approx((1.5 * 1.5 - got["plant.y"]) / 2.0, rel=1e-12)

    # parameters of the FMU are inputs like any other: a slower lag, from the initial value 0.2 m, held
    run.loom("set", "plant.tau=5 s", "plant.y0=200 mm", check=True)
    y = get(run, "plant.y")["plant.y"]
    assert y == fmpy_direct(lag, u=got["plant.u"], tau=5.0, y0=0.2, tag="door")["y"]
    assert y == pytest.approx(lag_closed_form(1.5, tau=5.0, y0=0.2, t=STOP), rel=1e-12)
    run.loom("set", "plant.frozen=true", check=True)
    assert get(run, "plant.y")["plant.y"] == pytest.approx(0.2, rel=1e-15)


def test_a_failed_simulation_fails_the_propagation_by_name_with_the_fmus_log(up, tmp_path, lag):
    run = up(project(tmp_path / "p", f"  plant:\n    fmu: {lag}\n    options: {{stop_time: 3 s, step_size: 10 ms}}\n"))
    run.loom("set", "stroke.setpoint=1500", check=True)
    before = run.loom("get", "--json", check=True).stdout
    proc = run.loom("set", "stroke.setpoint=1500000")  # 1500 m: within u's bounds, beyond what the FMU takes
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    line = proc.stderr.strip()
    assert line.startswith("loom set: plant: FMU Lag.fmu: the simulation stopped at t=0 s, before stop_time 3 s "
                           "(the FMU discarded a step or asked to terminate)")
    assert "the FMU's log: [error] logStatusError: u = 1500 m is beyond the actuator's range of 1000 m" in line
    assert run.loom("get", "--json", check=True).stdout == before  # nothing committed
    # and the same instance simulates again afterwards
    run.loom("set", "stroke.setpoint=-700", check=True)
    got = get(run, "plant.u", "plant.y")
    assert got["plant.y"] == fmpy_direct(lag, u=got["plant.u"])["y"]


def test_an_fmi3_fmu_by_model_exchange_and_by_cosimulation(up, tmp_path, lag3):
    # the path relative to the project file (`loom up` runs from another folder)
    (tmp_path / "p" / "models").mkdir(parents=True)
    shutil.copy(lag3, tmp_path / "p" / "models" / "Lag3.fmu")
    models = ("  plant:\n    fmu: models/Lag3.fmu\n    options: {interface: model-exchange, step_size: 0.01}\n"
              "  twin:\n    fmu: models/Lag3.fmu\n    options: {interface: co-simulation, step_size: 0.01}\n")
    run = up(project(tmp_path / "p", models, "  - plant.u <- stroke.position\n  - twin.u = stroke.position\n"))
    described = json.loads(run.loom("describe", "plant", "--json", check=True).stdout)
    params = {p["name"]: p for p in described["interface"]["parameters"]}
    assert params["mode"]["type"] == "choice" and params["mode"]["choices"] == ["normal", "doubled"]
    assert set(params) == {"tau", "gain", "y0", "u", "mode", "y"}  # time and der(y) are not parameters

    run.loom("set", "stroke.setpoint=1500", "plant.mode=doubled", "twin.mode=doubled", check=True)
    got = get(run, "plant.u", "twin.u", "plant.y", "twin.y")
    assert got["plant.u"] == got["twin.u"] == pytest.approx(1.5, rel=1e-15)
    me = fmpy_direct(lag3, fmi_type="ModelExchange", u=got["plant.u"], mode=2)["y"]
    cs = fmpy_direct(lag3, u=got["twin.u"], mode=2)["y"]
    assert got["plant.y"] == me and got["twin.y"] == cs
    exact = lag_closed_form(1.5, gain=3.0, t=STOP)  # mode doubled: k = 2 gain
    assert cs == pytest.approx(exact, rel=1e-12)
    assert me == pytest.approx(exact, rel=1e-5)  # CVode, at fmpy's default relative tolerance 1e-5


def _not_an_fmu(folder: Path) -> tuple[str, str]:
    (folder / "plain.fmu").write_text("not a zip")
    return "plain.fmu", r"models\.plant\.fmu: plain\.fmu is not an FMU: not a zip archive"


def _no_description(folder: Path) -> tuple[str, str]:
    with zipfile.ZipFile(folder / "empty.fmu", "w") as archive:
        archive.writestr("binaries/readme.txt", "no description here")
    return "empty.fmu", r"models\.plant\.fmu: empty\.fmu is not an FMU: the archive has no modelDescription\.xml"


def _missing(folder: Path) -> tuple[str, str]:
    return "nowhere/lag.fmu", r"models\.plant\.fmu: no FMU at nowhere/lag\.fmu \(.*nowhere/lag\.fmu is missing\)"


@pytest.mark.parametrize("make", [_missing, _not_an_fmu, _no_description])
def test_a_bad_fmu_path_is_refused_when_the_project_loads(tmp_path, make):
    folder = tmp_path / "p"
    folder.mkdir()
    fmu, message = make(folder)
    path = project(folder, f"  plant: {{fmu: {fmu}}}\n")
    proc = loom(tmp_path / ".loom", "up", str(path))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert re.search(rf"project\.yaml:4: {message}", proc.stderr.strip()), proc.stderr
    assert not (tmp_path / ".loom" / "up.json").exists()


def test_a_unit_without_a_pint_equivalent_is_refused_naming_the_variable(tmp_path):
    units = {"u": ("stride", None, None), "y": ("m", None, None)}
    lag = build_lag(tmp_path / "fmu", units=units,
                    unit_definitions={"stride": {"m": "1", "factor": "0.7"}, "m": {"m": "1"}})
    path = project(tmp_path / "p", f"  plant: {{fmu: {lag}, options: {{stop_time: 1}}}}\n")
    proc = loom(tmp_path / ".loom", "up", str(path))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr.splitlines()[0]
    assert "plant exited with code 2 while starting" in proc.stderr
    assert ("Lag.fmu: variable u: unit 'stride' (BaseUnit(m=1, factor=0.7, offset=0)) has no pint equivalent"
            in proc.stderr), proc.stderr


def test_bad_options_are_refused_naming_them(tmp_path, lag):
    # the model host's own check (every option's is in test_fmu_model.py), through `loom up`
    path = project(tmp_path / "p", f"  plant: {{fmu: {lag}, options: {{stop_time: 3 s, wobble: 1}}}}\n")
    proc = loom(tmp_path / ".loom", "up", str(path))
    assert proc.returncode == 1 and "plant exited with code 2 while starting" in proc.stderr
    assert "Lag.fmu: unknown option wobble (an FMU model takes start_time, stop_time," in proc.stderr, proc.stderr
    # the project file's own
    path = project(tmp_path / "p", f"  plant: {{fmu: {lag}, options: {{fmu: other.fmu}}}}\n")
    proc = loom(tmp_path / ".loom", "up", str(path))
    assert "project.yaml:4: models.plant.options: fmu is the entry's own key, not an option" in proc.stderr
    path = project(tmp_path / "p", f"  plant: {{fmu: {lag}, run: a.b:C}}\n")
    assert "models.plant: unknown key run; expected fmu, options, replicas" in \
        loom(tmp_path / ".loom", "up", str(path)).stderr


def test_math_of_the_closed_form_is_that_of_the_lag():
    # the oracle itself: y(0) = y0, y(inf) = k u, and tau y' = k u - y at t
    t, h = 1.3, 1e-6
    y = lag_closed_form(2.0, t=t)
    dy = (lag_closed_form(2.0, t=t + h) - lag_closed_form(2.0, t=t - h)) / (2 * h)
    assert lag_closed_form(2.0, y0=0.4, t=0.0) == pytest.approx(0.4, rel=1e-15)
    assert lag_closed_form(2.0, t=1e3) == pytest.approx(3.0, rel=1e-15)
    assert 2.0 * dy == pytest.approx(1.5 * 2.0 - y, rel=1e-8)
