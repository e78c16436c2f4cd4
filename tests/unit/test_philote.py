"""The Philote bridge in one process: the project entry, the unit table's edges, and the server's checks of what it
is sent (real gRPC on loopback; the interop with philote-mdo and OpenMDAO is tests/integration/test_philote.py)."""

from __future__ import annotations

from pathlib import Path

import grpc
import numpy as np
import pytest
from google.protobuf import empty_pb2

from loom import Model, ProjectError, ValueType
from loom.adapters.philote import _wire
from loom.adapters.philote._wire import data_pb2, disciplines_pb2_grpc
from loom.adapters.philote.model import PhiloteDiscipline
from loom.adapters.philote.server import ModelBackend, build_server, parse_selection
from loom.adapters.philote.units import UnitMappingError, from_openmdao, to_openmdao
from loom._exceptions import DeclarationError, LoomError
from loom.models.sellar import SellarDis1
from loom.project import PHILOTE_RUN, load_project


# -- the project entry -------------------------------------------------------------------------------------------

def _project(tmp_path: Path, entry: str) -> Path:
    path = tmp_path / "p.yaml"
    path.write_text(f"name: p\nmodels:\n  para: {entry}\n")
    return path


def test_a_philote_entry_is_hosted_as_the_adapters_model(tmp_path):
    project = load_project(_project(tmp_path, '{philote: "127.0.0.1:5000", options: {timeout: 5}}'))
    decl = project.models["para"]
    assert decl.run == PHILOTE_RUN and decl.address is None
    assert decl.options == {"timeout": 5, "address": "127.0.0.1:5000"}


@pytest.mark.parametrize("entry, says", [
    ('{philote: "127.0.0.1:5000", run: "a.b:C"}', "models.para: has philote and run; give one"),
    ('{philote: "127.0.0.1:5000", address: "127.0.0.1:5001"}', "models.para: has philote and address; give one"),
    ('{philote: "nowhere"}', "models.para.philote: 'nowhere' is not of the form host:port"),
    ('{philote: "127.0.0.1:0"}', "is not of the form host:port (port 1 to 65535)"),
])
def test_a_bad_philote_entry_is_refused_by_line(tmp_path, entry, says):
    with pytest.raises(ProjectError, match=r"p\.yaml:3") as caught:
        load_project(_project(tmp_path, entry))
    assert says in str(caught.value)


# -- units -------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("pint_unit, om_unit", [
    ("", None), ("m", "m"), ("kg*m/s**2", "kg*m/s**2"), ("N*m", "N*m"), ("W/(m**2*K)", "W/(m**2*degK)"),
    ("1/s", "1/s"), ("degC", "degC"), ("lbf/inch**2", "lbf/inch**2"), ("kWh", "kW*h"), ("kWh**2", "(kW*h)**2"),
])
def test_pint_units_map_to_openmdaos(pint_unit, om_unit):
    assert to_openmdao(pint_unit) == om_unit


@pytest.mark.parametrize("unit, says", [
    ("EUR", "EUR has no OpenMDAO equivalent"),
    ("degC/s", "delta_degree_Celsius has no OpenMDAO equivalent"),  # pint reads a rate of degC as a difference
    ("furlong", "furlong has no OpenMDAO equivalent"),
])
def test_a_pint_unit_without_an_openmdao_equivalent_is_named(unit, says):
    with pytest.raises(UnitMappingError) as caught:
        to_openmdao(unit)
    assert says in caught.value.message


@pytest.mark.parametrize("unit, says", [
    ("furlong", "furlong has no Loom equivalent"),
    ("m;import os", "is not an OpenMDAO unit"),
    ("m" * 300, "is not an OpenMDAO unit"),
    ("m**999", "exponent"),
])
def test_an_openmdao_unit_without_a_loom_equivalent_is_named(unit, says):
    with pytest.raises(UnitMappingError) as caught:
        from_openmdao(unit)
    assert says in caught.value.message


def test_openmdao_units_read_back_as_pint():
    assert from_openmdao("m**2") == "meter**2"
    assert from_openmdao("lbm/ft**3") == "pound/foot**3"
    assert from_openmdao("") == "" and from_openmdao("None") == ""


def test_selections_name_each_path():
    assert parse_selection("x=design.x, design.z1", "--inputs") == [("x", "design.x"), ("design__z1", "design.z1")]
    with pytest.raises(LoomError, match="'1x' is not a valid Philote variable name"):
        parse_selection("1x=design.x", "--inputs")


# -- the server's checks, over real gRPC ---------------------------------------------------------------------------

class Wide(Model):
    """An array of 5 through a chunk of 2 doubles, a choice, an integer."""

    def setup(self):
        self.add_input("v", type=ValueType.ARRAY, shape=(5,), unit="mm", default=np.arange(5.0))
        self.add_input("n", type=ValueType.INTEGER, default=2, minimum=1)
        self.add_input("mode", type=ValueType.CHOICE, choices=("a", "b"))
        self.add_output("w", type=ValueType.ARRAY, shape=(5,), unit="mm")
        self.add_output("label", type=ValueType.TEXT)

    def evaluate(self, inputs):
        return {"w": inputs["n"] * np.asarray(inputs["v"]), "label": f"{inputs['mode']}{inputs['n']}"}


@pytest.fixture
def serve():
    servers = []

    def start(model: Model) -> str:
        served = build_server(ModelBackend(model))
        served.server.start()
        servers.append(served.server)
        return f"127.0.0.1:{served.port}"

    yield start
    for server in servers:
        server.stop(None).wait()


def _stubs(address: str):
    channel = grpc.insecure_channel(address)
    return channel, disciplines_pb2_grpc.DisciplineServiceStub(channel), disciplines_pb2_grpc.ExplicitServiceStub(channel)


def _array(name: str, start: int, end: int, data, kind=data_pb2.kInput):
    return data_pb2.VariableMessage(continuous=data_pb2.Array(name=name, type=kind, start=start, end=end, data=data))


def test_a_loom_model_round_trips_through_a_loom_philote_client_in_small_chunks(serve):
    address = serve(Wide())
    model = PhiloteDiscipline(address=address, chunk=2, discrete={"n": "integer", "mode": "text", "label": "text"})
    try:
        assert {p.name: (p.type, p.unit) for p in model.interface.parameters} == {
            "v": (ValueType.ARRAY, "millimeter"), "n": (ValueType.INTEGER, ""), "mode": (ValueType.TEXT, ""),
            "w": (ValueType.ARRAY, "millimeter"), "label": (ValueType.TEXT, "")}
        out = model.evaluate({"v": np.array([1.0, 2, 3, 4, 5]), "n": 3, "mode": "b"})
        assert np.array_equal(out["w"], [3.0, 6, 9, 12, 15]) and out["label"] == "b3"
    finally:
        model.close()


def test_a_discrete_variable_without_its_type_is_refused_naming_it(serve):
    address = serve(Wide())
    with pytest.raises(DeclarationError, match=r"input n: a discrete variable; say what it holds"):
        PhiloteDiscipline(address=address, discrete={"mode": "text", "label": "text"})
    with pytest.raises(DeclarationError, match=r"unknown option bogus"):
        PhiloteDiscipline(address=address, bogus=1)


def test_an_unreachable_discipline_fails_the_start_by_address():
    with pytest.raises(DeclarationError, match=r"philote 127\.0\.0\.1:1: SetStreamOptions failed: UNAVAILABLE"):
        PhiloteDiscipline(address="127.0.0.1:1", timeout=2)


def test_the_server_declares_variables_and_partials(serve):
    channel, disc, _ = _stubs(serve(SellarDis1()))
    with channel:
        metas = list(disc.GetVariableDefinitions(empty_pb2.Empty()))
        assert [(m.name, m.type, list(m.shape), m.units) for m in metas] == [
            ("z1", data_pb2.kInput, [1], ""), ("z2", data_pb2.kInput, [1], ""), ("x", data_pb2.kInput, [1], ""),
            ("y2", data_pb2.kInput, [1], ""), ("y1", data_pb2.kOutput, [1], "")]
        assert [(p.name, p.subname) for p in disc.GetPartialDefinitions(empty_pb2.Empty())] == [
            ("y1", "z1"), ("y1", "z2"), ("y1", "x"), ("y1", "y2")]
        options = disc.GetAvailableOptions(empty_pb2.Empty())
        assert list(options.options) == ["partials_fd_step", "partials_fd_form"]  # the statement: partials by FD
        info = disc.GetInfo(empty_pb2.Empty())
        assert info.name == "SellarDis1" and info.provides_gradients


@pytest.mark.parametrize("messages, says", [
    ([_array("q", 0, 0, [1.0])], "input 'q' is not declared"),
    ([_array("z1", 0, 1, [1.0, 2.0])], "input z1: chunk [0, 1] with 2 values does not fit its 1 values"),
    ([_array("z1", 0, 0, [20.0])], "SellarDis1.z1"),
    ([_array("y1", 0, 0, [1.0], kind=data_pb2.kOutput)], "y1: an explicit discipline takes inputs, not outputs"),
    ([_array("z1", 0, 0, [])], "input z1: an empty chunk"),
])
def test_bad_compute_input_is_refused_naming_the_variable(serve, messages, says):
    channel, _, explicit = _stubs(serve(SellarDis1()))
    with channel, pytest.raises(grpc.RpcError) as caught:
        list(explicit.ComputeFunction(iter(messages)))
    assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert says in caught.value.details()


def test_bad_options_are_refused(serve):
    from google.protobuf import struct_pb2

    channel, disc, _ = _stubs(serve(SellarDis1()))
    with channel:
        for fields, says in [({"colour": "red"}, "unknown option colour"),
                             ({"partials_fd_step": 2.0}, "partials_fd_step: 2.0 is not a number between 0 and 1"),
                             ({"partials_fd_form": "sideways"}, "partials_fd_form: 'sideways' is not one of")]:
            options = struct_pb2.Struct()
            options.update(fields)
            with pytest.raises(grpc.RpcError) as caught:
                disc.SetOptions(data_pb2.DisciplineOptions(options=options))
            assert caught.value.code() == grpc.StatusCode.INVALID_ARGUMENT and says in caught.value.details()
        with pytest.raises(grpc.RpcError, match="num_double: 0 is not from 1"):
            disc.SetStreamOptions(data_pb2.StreamOptions(num_double=0))


def test_a_blob_or_open_array_cannot_be_served():
    class Blobby(Model):
        def setup(self):
            self.add_input("b", type=ValueType.BLOB, default=b"")
            self.add_input("a", type=ValueType.ARRAY, default=np.zeros(2))
            self.add_output("y")

        def evaluate(self, inputs):
            return {"y": 0.0}

    with pytest.raises(LoomError, match=r"Blobby\.b: a blob has no Philote equivalent; Blobby\.a: an array of open"):
        ModelBackend(Blobby())


def test_chunks_follow_philotes_inclusive_end():
    messages = list(_wire.chunks("v", data_pb2.kOutput, np.arange(5.0), 2))
    assert [(m.continuous.start, m.continuous.end, list(m.continuous.data)) for m in messages] == [
        (0, 1, [0.0, 1.0]), (2, 3, [2.0, 3.0]), (4, 4, [4.0])]


def test_a_failing_model_fails_the_compute_naming_it(serve):
    from loom import AnalysisError

    class Fussy(Model):
        def setup(self):
            self.add_input("x")
            self.add_output("y")

        def evaluate(self, inputs):
            raise AnalysisError("Fussy", f"x = {inputs['x']} is not computable")

    channel, _, explicit = _stubs(serve(Fussy()))
    with channel, pytest.raises(grpc.RpcError) as caught:
        list(explicit.ComputeFunction(iter([_array("x", 0, 0, [3.0])])))
    assert caught.value.code() == grpc.StatusCode.INTERNAL
    assert caught.value.details() == "Fussy: x = 3.0 is not computable"
