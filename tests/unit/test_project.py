"""The project file: loading (no models needed) and binding (against interfaces)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loom import Model, NotFoundError, ProjectError, ValueType
from loom.project import (
    DEFAULT_MAX_ITERATIONS,
    DEFAULT_MODEL_TIMEOUT,
    DEFAULT_TOLERANCE,
    ConnectionDecl,
    ModelDecl,
    SolverSettings,
    bind,
    load_project,
)
from loom.units import registry


def write(tmp_path: Path, text: str, name: str = "door.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return path


def load_error(tmp_path: Path, text: str) -> ProjectError:
    path = write(tmp_path, text)
    with pytest.raises(ProjectError) as info:
        load_project(path)
    assert info.value.file == str(path)
    return info.value


MODELS = """
name: door
models:
  form: {run: loom.models.form:DoorForm}
  glass: {address: 127.0.0.1:50071}
  cost: {run: loom.models.cost:Cost}
"""


# -- loading: what a good file gives ----------------------------------------------------------------------------------

def test_loads_models_connections_and_settings(tmp_path):
    path = write(tmp_path, """
        name: loop-example
        models:
          sizing:
            run: loom.adapters.examples:Sizing
            options: {stiffness: 3.0, labels: [a, b]}
          legacy:
            address: 127.0.0.1:50071
        connections:
          - legacy.height <- sizing.height          # plain
          - sizing.load = legacy.mass * 1.05 + legacy.extra
        solver:
          tolerance: 1e-10
          max_iterations: 100
          aitken: true
          max_relaxation: 0.8
          model_timeout: 2 min
          state: run/state
        """)
    project = load_project(path)
    assert project.name == "loop-example"
    assert project.path == path.resolve()
    assert project.file == str(path)
    assert project.models == {
        "sizing": ModelDecl("sizing", "loom.adapters.examples:Sizing", None, {"stiffness": 3.0, "labels": ["a", "b"]},
                            3),
        "legacy": ModelDecl("legacy", None, "127.0.0.1:50071", {}, 6),
    }
    assert project.models["sizing"].module == "loom.adapters.examples"
    assert project.models["sizing"].class_name == "Sizing"
    assert project.connections == [
        ConnectionDecl("legacy.height", ("sizing.height",), None, 9),
        ConnectionDecl("sizing.load", ("legacy.mass", "legacy.extra"), "legacy.mass * 1.05 + legacy.extra", 10),
    ]
    assert project.connections[0].text == "legacy.height <- sizing.height"
    assert project.connections[1].text == "sizing.load = legacy.mass * 1.05 + legacy.extra"
    assert project.settings == SolverSettings(tolerance=1e-10, max_iterations=100, aitken=True, max_relaxation=0.8,
                                              model_timeout=120.0)
    assert project.state_dir == (tmp_path / "run" / "state").resolve()


def test_defaults_apply_when_solver_and_connections_are_left_out(tmp_path):
    project = load_project(write(tmp_path, "name: solo\nmodels:\n  form: {run: a.b:C}\n"))
    assert project.connections == []
    assert project.settings == SolverSettings()
    assert project.settings.tolerance == DEFAULT_TOLERANCE == 1e-8
    assert project.settings.max_iterations == DEFAULT_MAX_ITERATIONS == 50
    assert project.settings.model_timeout == DEFAULT_MODEL_TIMEOUT == 30.0
    assert project.settings.aitken is False and project.settings.max_relaxation == 1.0
    assert project.state_dir == (tmp_path / ".loom" / "state").resolve()


def test_a_timeout_may_be_a_bare_number_of_seconds(tmp_path):
    project = load_project(write(tmp_path, MODELS + "solver: {model_timeout: 2.5}\n"))
    assert project.settings.model_timeout == 2.5


def test_connections_without_spaces_and_with_comparisons_parse(tmp_path):
    project = load_project(write(tmp_path, MODELS + textwrap.dedent("""
        connections:
          - glass.h<-form.h
          - cost.flag = glass.h >= 2 and glass.h != 3
        """)))
    assert project.connections[0].sources == ("form.h",)
    assert project.connections[1].expression_text == "glass.h >= 2 and glass.h != 3"


# -- loading: every bad input, with its line --------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "line", "what"), [
    ("name: door\nmodels: [\n", 3, "YAML syntax error: expected the node content, but found '<stream end>'"),
    ("name: door\n  models: x\n", 2, "YAML syntax error: mapping values are not allowed here"),
    ("- a\n- b\n", 1, "a project file is a mapping with name, models, connections and solver"),
    ("models:\n  form: {run: a.b:C}\n", 1, "missing required key name"),
    ("name: x\n", 1, "missing required key models"),
    ("name: x\nmodels: {form: {run: a.b:C}}\nsolvr: {}\n", 3,
     "unknown key solvr (did you mean solver?); expected name, models, connections, solver, security"),
    ("name: x\nname: y\nmodels: {form: {run: a.b:C}}\n", 2, "key name appears twice (first at line 1)"),
    ("name: [x]\nmodels: {form: {run: a.b:C}}\n", 1, "name: expected text, got a list"),
    ("name: x\nmodels: {}\n", 2, "models: a project needs at least one model"),
    ("name: x\nmodels: [form]\n", 2, "models: expected a mapping, got a list"),
    ("name: x\nmodels:\n  form: {run: a.b:C}\n  form: {run: a.b:D}\n", 4,
     "models: model form is declared twice (first at line 3)"),
    ("name: x\nmodels:\n  my-form: {run: a.b:C}\n", 3,
     "models: 'my-form' is not a valid model name (letters, digits and _, not starting with a digit, "
     "not a Python keyword)"),
    ("name: x\nmodels:\n  class: {run: a.b:C}\n", 3,
     "models: 'class' is not a valid model name (letters, digits and _, not starting with a digit, "
     "not a Python keyword)"),
    ("name: x\nmodels:\n  form: a.b:C\n", 3, "models.form: expected a mapping with run or address, got 'a.b:C'"),
    ("name: x\nmodels:\n  form: {}\n", 3, "models.form: needs run (package.module:Class) or address (host:port)"),
    ("name: x\nmodels:\n  form: {run: a.b:C, address: 'h:1'}\n", 3, "models.form: has both run and address; give one"),
    ("name: x\nmodels:\n  form:\n    run: a.b:C\n    opts: {}\n", 5,
     "models.form: unknown key opts (did you mean options?); expected run, address, options, replicas, philote"),
    ("name: x\nmodels:\n  form:\n    run: a.b.C\n", 4, "models.form.run: 'a.b.C' is not of the form package.module:Class"),
    ("name: x\nmodels:\n  form:\n    run: 'a b:C'\n", 4,
     "models.form.run: 'a b:C' is not of the form package.module:Class"),
    ("name: x\nmodels:\n  form:\n    address: localhost\n", 4,
     "models.form.address: 'localhost' is not of the form host:port (port 1 to 65535)"),
    ("name: x\nmodels:\n  form:\n    address: 'localhost:70000'\n", 4,
     "models.form.address: 'localhost:70000' is not of the form host:port (port 1 to 65535)"),
    ("name: x\nmodels:\n  form:\n    address: 'h:1'\n    options: {a: 1}\n", 5,
     "models.form.options: options apply only to a model with run"),
    ("name: x\nmodels:\n  form:\n    run: a.b:C\n    options: [1]\n", 5,
     "models.form.options: expected a mapping, got a list"),
    ("name: x\nmodels:\n  form:\n    run: a.b:C\n    options: {1x: 1}\n", 5,
     "models.form.options: '1x' is not a keyword argument name"),
])
def test_reports_bad_structure_with_file_and_line(tmp_path, text, line, what):
    error = load_error(tmp_path, text)
    assert (error.line, error.what) == (line, what)
    assert str(error) == f"{error.file}:{line}: {what}"


def test_an_empty_or_missing_file_is_named(tmp_path):
    error = load_error(tmp_path, "")
    assert str(error) == f"{tmp_path / 'door.yaml'}: the project file is empty"
    with pytest.raises(ProjectError) as info:
        load_project(tmp_path / "none.yaml")
    assert str(info.value) == f"{tmp_path / 'none.yaml'}: cannot read the project file: No such file or directory"


@pytest.mark.parametrize(("connections", "line", "what"), [
    ("  - glass.h -> form.h\n", 7,
     "'glass.h -> form.h' is not a connection; write \"target <- source\" or \"target = expression\""),
    ("  - glass.h == form.h\n", 7,
     "'glass.h == form.h' is not a connection; write \"target <- source\" or \"target = expression\""),
    ("  - {glass.h: form.h}\n", 7,
     "connections: a connection is text, got a mapping; write \"target <- source\" or \"target = expression\""),
    ("  - glassh <- form.h\n", 7, "the target 'glassh' is not of the form model.param"),
    ("  - glass.h.x <- form.h\n", 7, "the target 'glass.h.x' is not of the form model.param"),
    ("  - glas.h <- form.h\n", 7, "glas.h: unknown model glas (did you mean glass?)"),
    ("  - glass.h <- frm.h\n", 7, "frm.h: unknown model frm (did you mean form?)"),
    ("  - glass.h <- form.h * 2\n", 7,
     'glass.h <- form.h * 2: the source of a plain connection is model.param; for an expression write '
     '"glass.h = form.h * 2"'),
    ("  - cost.m = glass.mass * 1.05 +\n", 7, '"glass.mass * 1.05 +": does not parse (invalid syntax at column 19)'),
    ("  - cost.m = __import__('os').system('x')\n", 7,
     '"__import__(\'os\').system(\'x\')": function __import__(\'os\').system is not allowed'),
    ("  - cost.m = glas.mass * 2\n", 7, "glas.mass: unknown model glas (did you mean glass?)"),
    ("  - cost.m = 3.5\n", 7, '"3.5": the expression reads no parameter; give the input a value instead'),
    ("  - glass.h <- form.h\n  - cost.m = form.x\n  - glass.h = form.h * 2\n", 9,
     "glass.h has two sources: this connection and the one at line 7"),
])
def test_reports_bad_connections_with_their_line(tmp_path, connections, line, what):
    error = load_error(tmp_path, MODELS + "connections:\n" + connections)
    assert (error.line, error.what) == (line, what)


def test_reports_connections_that_are_not_a_list(tmp_path):
    error = load_error(tmp_path, MODELS + "connections: glass.h <- form.h\n")
    assert (error.line, error.what) == (6, "connections: expected a list, got 'glass.h <- form.h'")


@pytest.mark.parametrize(("solver", "what"), [
    ("tolerance: 0", "solver.tolerance: must be a number above 0, got '0'"),
    ("tolerance: -1e-3", "solver.tolerance: must be a number above 0, got '-1e-3'"),
    ("tolerance: small", "solver.tolerance: must be a number above 0, got 'small'"),
    ("tolerance: .inf", "solver.tolerance: must be a number above 0, got '.inf'"),
    ("tolerance: true", "solver.tolerance: must be a number above 0, got 'true'"),
    ("max_iterations: 0", "solver.max_iterations: must be an integer of at least 1, got '0'"),
    ("max_iterations: 2.5", "solver.max_iterations: must be an integer of at least 1, got '2.5'"),
    ("aitken: maybe", "solver.aitken: must be true or false, got 'maybe'"),
    ("max_relaxation: 0", "solver.max_relaxation: must be a number above 0, got '0'"),
    ("model_timeout: 0 s", "solver.model_timeout: must be above 0 s, got 0 s"),
    ("model_timeout: -2", "solver.model_timeout: must be above 0 s, got -2"),
    ("model_timeout: 30 m",
     "solver.model_timeout: '30 m' is not a time such as 30 s (m is [length], expected [time])"),
    ("model_timeout: soon", "solver.model_timeout: 'soon' is not a time such as 30 s (it does not read as a quantity)"),
    ("model_timeout: [1]", "solver.model_timeout: expected a time such as 30 s, got a list"),
    ("state: ''", "solver.state: expected text, got ''"),
    ("tolerence: 1", "solver: unknown key tolerence (did you mean tolerance?); expected tolerance, max_iterations, "
                     "aitken, max_relaxation, model_timeout, state"),
])
def test_reports_bad_settings_with_their_line(tmp_path, solver, what):
    error = load_error(tmp_path, MODELS + "solver:\n  " + solver + "\n")
    assert (error.line, error.what) == (7, what)


# -- binding ----------------------------------------------------------------------------------------------------------

class Form(Model):
    def setup(self):
        self.add_input("scale", default=1.0)
        self.add_input("clearance_in", unit="mm")
        self.add_output("height", unit="mm", depends_on=["scale"])
        self.add_output("temperature", unit="degC")
        self.add_output("label", type=ValueType.TEXT)
        self.add_output("mode", type=ValueType.CHOICE, choices=["fast", "slow"])
        self.add_output("points", type=ValueType.ARRAY, unit="mm", shape=(4, 3))
        self.add_output("count", type=ValueType.INTEGER)
        self.add_output("angle", unit="deg")
        self.add_output("mesh", type=ValueType.BLOB, media_type="model/stl")

    def evaluate(self, inputs):
        return {}


class Glass(Model):
    def setup(self):
        self.add_input("height", unit="m")
        self.add_input("temperature", unit="K")
        self.add_input("thickness", unit="mm", default=4.0)
        self.add_input("note", type=ValueType.TEXT)
        self.add_input("mode", type=ValueType.CHOICE, choices=["fast"])
        self.add_input("points", type=ValueType.ARRAY, unit="m", shape=(-1, 3), default=np.zeros((1, 3)))
        self.add_input("wide", type=ValueType.ARRAY, unit="m", shape=(5, 3), default=np.zeros((5, 3)))
        self.add_input("count", type=ValueType.INTEGER)
        self.add_input("ratio")
        self.add_input("ok", type=ValueType.BOOLEAN)
        self.add_input("mesh", type=ValueType.BLOB, default=b"", media_type="model/gltf-binary")
        self.add_output("mass", unit="kg")
        self.add_output("clearance", unit="mm")

    def evaluate(self, inputs):
        return {}


class Cost(Model):
    def setup(self):
        self.add_input("pane_mass", unit="kg")
        self.add_input("length", unit="mm")
        self.add_input("total_length", unit="m")
        self.add_input("count", type=ValueType.INTEGER)
        self.add_input("flag", type=ValueType.BOOLEAN)
        self.add_output("total", unit="EUR")

    def evaluate(self, inputs):
        return {}


INTERFACES = {"form": Form().interface, "glass": Glass().interface, "cost": Cost().interface}
BIND_MODELS = """
name: door
models:
  form: {run: a.b:Form}
  glass: {run: a.b:Glass}
  cost: {run: a.b:Cost}
connections:
"""


def bound(tmp_path, *connections):
    text = BIND_MODELS + "".join(f"  - {c}\n" for c in connections)
    return bind(load_project(write(tmp_path, text)), INTERFACES)


def bind_error(tmp_path, *connections) -> ProjectError:
    with pytest.raises(ProjectError) as info:
        bound(tmp_path, *connections)
    assert info.value.file == str(tmp_path / "door.yaml")
    return info.value


def test_plain_connections_convert_units_with_a_fixed_affine_map(tmp_path):
    b = bound(tmp_path, "glass.height <- form.height", "glass.temperature <- form.temperature",
              "form.clearance_in <- glass.clearance")
    height, temperature, clearance = b.connections
    assert (height.scale, height.offset) == (pytest.approx(0.001), 0.0)
    assert height.compute({"form.height": 812.0}) == pytest.approx(0.812)
    assert (temperature.scale, temperature.offset) == (1.0, pytest.approx(273.15))
    assert temperature.compute({"form.temperature": 20.0}) == pytest.approx(293.15)
    assert clearance.compute({"glass.clearance": 4.0}) == 4.0
    assert (height.target, height.sources, height.expression_text, height.line) == (
        "glass.height", ("form.height",), None, 7)


def test_plain_connections_pass_other_types_through(tmp_path):
    b = bound(tmp_path, "glass.note <- form.label", "glass.points <- form.points", "glass.count <- form.count",
              "cost.count <- form.count")
    note, points, count, _ = b.connections
    assert note.compute({"form.label": "hello"}) == "hello"
    np.testing.assert_allclose(points.compute({"form.points": np.full((4, 3), 1000.0)}), np.ones((4, 3)))
    assert count.compute({"form.count": 3}) == 3 and type(count.compute({"form.count": 3})) is int


def test_a_choice_may_feed_text_and_an_integer_may_feed_a_real(tmp_path):
    b = bound(tmp_path, "glass.note <- form.mode", "glass.ratio <- form.count")
    assert b.connections[0].compute({"form.mode": "fast"}) == "fast"
    assert b.connections[1].compute({"form.count": 3}) == 3.0


def test_expressions_convert_sources_to_base_units_and_the_result_to_the_target_unit(tmp_path):
    b = bound(tmp_path, "cost.length = form.height + glass.clearance * 2",
              "cost.total_length = sum(form.points) / 12 + form.height")
    length, total = b.connections
    assert length.compute({"form.height": 800.0, "glass.clearance": 4.0}) == pytest.approx(808.0)
    assert (length.scale, length.offset) == (pytest.approx(1000.0), 0.0)
    assert total.compute({"form.points": np.full((4, 3), 100.0), "form.height": 800.0}) == pytest.approx(0.9)
    assert length.sources == ("form.height", "glass.clearance")
    assert length.expression_text == "form.height + glass.clearance * 2"


def test_an_expression_may_give_an_array_a_truth_value_or_an_integer(tmp_path):
    b = bound(tmp_path, "glass.points = form.points * 2", "cost.flag = form.height > glass.clearance",
              "cost.count = ceil(form.height / glass.clearance / 10)", "glass.ratio = sin(form.angle)")
    points, flag, count, ratio = b.connections
    np.testing.assert_allclose(points.compute({"form.points": np.full((4, 3), 500.0)}), np.ones((4, 3)))
    assert flag.compute({"form.height": 812.0, "glass.clearance": 4.0}) is True
    given = {"form.height": 812.0, "glass.clearance": 4.0}
    assert count.compute(given) == 21 and type(count.compute(given)) is int
    assert ratio.compute({"form.angle": 30.0}) == pytest.approx(0.5)


def test_free_inputs_are_the_inputs_no_connection_drives(tmp_path):
    b = bound(tmp_path, "glass.height <- form.height", "cost.pane_mass = glass.mass * 1.05")
    assert b.free_inputs == (
        "cost.count", "cost.flag", "cost.length", "cost.total_length",
        "form.clearance_in", "form.scale",
        "glass.count", "glass.mesh", "glass.mode", "glass.note", "glass.ok", "glass.points", "glass.ratio",
        "glass.temperature", "glass.thickness", "glass.wide",
    )


def test_spec_finds_a_parameter_or_says_what_is_unknown(tmp_path):
    b = bound(tmp_path)
    assert b.spec("glass.thickness").unit == "mm"
    with pytest.raises(NotFoundError) as info:
        b.spec("glass.thicknes")
    assert info.value.message == "unknown parameter glass.thicknes (did you mean thickness?)"
    with pytest.raises(NotFoundError) as info:
        b.spec("glas.thickness")
    assert info.value.message == "unknown parameter glas.thickness: no model glas (did you mean glass?)"


def test_the_bound_project_carries_its_graph(tmp_path):
    b = bound(tmp_path, "glass.height <- form.height", "form.clearance_in <- glass.clearance")
    assert b.graph.loops() == [("form", "glass")]
    assert b.interfaces["glass"] is INTERFACES["glass"]


@pytest.mark.parametrize(("connection", "what"), [
    ("glass.heigth <- form.height", "glass.heigth: glass has no parameter heigth (did you mean height?)"),
    ("glass.height <- form.hieght", "form.hieght: form has no parameter hieght (did you mean height?)"),
    ("glass.zzz <- form.height", "glass.zzz: glass has no parameter zzz"),
    ("glass.mass <- form.height", "glass.mass is an output of glass; a connection drives an input"),
    ("glass.height <- form.scale", "form.scale is an input of form; a connection reads an output"),
    ("glass.ratio = form.scale * 2", "form.scale is an input of form; a connection reads an output"),
    ("glass.height <- form.label", "cannot connect form.label (text) to glass.height (real)"),
    ("glass.note <- form.height", "cannot connect form.height (real) to glass.note (text)"),
    ("glass.height <- form.points", "cannot connect form.points (array) to glass.height (real)"),
    ("glass.mode <- form.mode", "cannot connect form.mode to glass.mode: slow is not a choice of glass.mode"),
    ("glass.wide <- form.points", "cannot connect form.points (shape 4x3) to glass.wide (shape 5x3)"),
    ("glass.mesh <- form.mesh", "cannot connect form.mesh (model/stl) to glass.mesh (model/gltf-binary)"),
    ("glass.temperature <- form.height", "cannot connect form.height in mm ([length]) to glass.temperature in "
                                         "K ([temperature])"),
    ("glass.ratio <- form.height", "cannot connect form.height in mm ([length]) to glass.ratio in dimensionless"),
    ("glass.thickness <- glass.mass",
     "cannot connect glass.mass in kg ([mass]) to glass.thickness in mm ([length])"),
])
def test_reports_plain_connections_that_do_not_fit_the_interfaces(tmp_path, connection, what):
    error = bind_error(tmp_path, "cost.pane_mass <- glass.mass", connection)
    assert (error.line, error.what) == (8, what)
    assert str(error) == f"{tmp_path / 'door.yaml'}:8: {what}"


@pytest.mark.parametrize(("connection", "what"), [
    ("cost.length = form.height + glass.mass",
     '"form.height + glass.mass": in form.height + glass.mass, m ([length]) and kg ([mass]) do not match'),
    ("cost.length = exp(form.height)",
     '"exp(form.height)": in exp(form.height), the argument must be dimensionless, not m ([length])'),
    ("cost.length = glass.mass * 2",
     '"glass.mass * 2": gives kg ([mass]), but cost.length is in mm ([length])'),
    ("cost.length = form.height / glass.clearance",
     '"form.height / glass.clearance": gives a dimensionless value, but cost.length is in mm ([length])'),
    ("cost.length = form.label * 2", '"form.label * 2": form.label is text; an expression reads numbers'),
    ("cost.length = form.points * 2",
     '"form.points * 2": gives an array of numbers, but cost.length is real (reduce it with sum, mean, min, max '
     "or norm)"),
    ("glass.points = sum(form.points)", '"sum(form.points)": gives a number, but glass.points is array'),
    ("glass.wide = form.points * 2", '"form.points * 2": gives shape 4x3, but glass.wide has shape 5x3'),
    ("cost.length = form.height > 2", '"form.height > 2": in form.height > 2, m ([length]) and dimensionless do '
                                      "not match"),
    ("cost.flag = form.height * 2", '"form.height * 2": gives a number, but cost.flag is boolean'),
    ("cost.length = form.height > form.height",
     '"form.height > form.height": gives a truth value, but cost.length is real'),
    ("glass.note = form.height * 2", '"form.height * 2": gives a number, but glass.note is text'),
    ("cost.count = form.temperature * 1", '"form.temperature * 1": gives K ([temperature]), but cost.count is in '
                                          "dimensionless"),
])
def test_reports_expressions_that_do_not_fit_the_interfaces(tmp_path, connection, what):
    error = bind_error(tmp_path, "cost.pane_mass <- glass.mass", connection)
    assert (error.line, error.what) == (8, what)


def test_a_model_without_an_interface_is_reported_at_its_line(tmp_path):
    project = load_project(write(tmp_path, BIND_MODELS))
    with pytest.raises(ProjectError) as info:
        bind(project, {"form": INTERFACES["form"], "glass": INTERFACES["glass"]})
    assert str(info.value) == f"{tmp_path / 'door.yaml'}:5: model cost: no interface (is the model running?)"


@settings(max_examples=60, deadline=None)
@given(st.floats(min_value=-1e5, max_value=1e5), st.floats(min_value=-50, max_value=500),
       st.floats(min_value=0.0, max_value=1e3))
def test_bound_expressions_agree_with_pint(height_mm, temperature_c, clearance_mm):
    project = load_project(Path(__file__).parent / "data" / "units.yaml")
    b = bind(project, INTERFACES)
    values = {"form.height": height_mm, "form.temperature": temperature_c, "glass.clearance": clearance_mm}
    q = registry.Quantity
    want = ((q(height_mm, "mm") + 2 * q(clearance_mm, "mm")).to("m").magnitude,
            q(temperature_c, "degC").to("K").magnitude,
            (q(height_mm, "mm") * 3).to("mm").magnitude)
    got = tuple(c.compute(values) for c in b.connections)
    assert got == pytest.approx(want, rel=1e-12, abs=1e-9)


def test_replicas_are_read_and_checked(tmp_path):
    from loom.project import load_project

    good = tmp_path / "good.yaml"
    good.write_text("name: r\nmodels:\n  glass: {run: 'a.b:C', replicas: 3}\n  cost: {run: 'a.b:D'}\n")
    project = load_project(good)
    assert (project.models["glass"].replicas, project.models["cost"].replicas) == (3, 1)
    for text, message in [
        ("  glass: {run: 'a.b:C', replicas: 0}\n", ":3: models.glass.replicas: expected a whole number from 1 to 32, got '0'"),
        ("  glass: {run: 'a.b:C', replicas: two}\n", ":3: models.glass.replicas: expected a whole number from 1 to 32, got 'two'"),
        ("  glass: {address: 'h:1', replicas: 2}\n", ":3: models.glass.replicas: replicas apply only to a model with run"),
    ]:
        bad = tmp_path / "bad.yaml"
        bad.write_text("name: r\nmodels:\n" + text)
        with pytest.raises(ProjectError) as err:
            load_project(bad)
        assert err.value.message == f"{bad}{message}"
