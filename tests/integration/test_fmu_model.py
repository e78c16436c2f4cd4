"""FmuModel in this process, on FMUs the tests build: options, steady state, FMI 3.0 types, and the unit map.

(test_fmu.py runs the same FMUs as models of real projects.)
"""

from __future__ import annotations

import math
import types
from pathlib import Path

import fmpy
import pytest

from loom import AnalysisError, ValueType
from loom._exceptions import DeclarationError
from loom.adapters.fmu import FmuModel, pint_unit
from loom.units import conversion

from .fmus import build_lag, build_lag2, build_lag3, lag_closed_form

LAG_INPUTS = {"tau": 2.0, "gain": 1.5, "y0": 0.0, "frozen": False, "tag": "lag", "u": 1.5}
LAG3_INPUTS = {"tau": 2.0, "gain": 1.5, "y0": 0.0, "u": 1.5, "mode": "normal"}


@pytest.fixture(scope="module")
def lag(tmp_path_factory) -> Path:
    return build_lag(tmp_path_factory.mktemp("fmi2"))


@pytest.fixture(scope="module")
def lag3(tmp_path_factory) -> Path:
    return build_lag3(tmp_path_factory.mktemp("fmi3"))


def test_every_evaluation_starts_afresh_on_the_reused_instance(lag):
    model = FmuModel(fmu=str(lag), stop_time=3.0, step_size=0.01)
    first = model.evaluate(LAG_INPUTS)
    model.evaluate({**LAG_INPUTS, "u": 40.0, "y0": 3.0})
    assert model.evaluate(LAG_INPUTS) == first  # reset between calls: no state carried over
    assert first["y"] == pytest.approx(lag_closed_form(1.5, t=3.0), rel=1e-12)
    model.close()


def test_time_options_take_quantities_and_the_fmus_default_experiment(lag3):
    model = FmuModel(fmu=str(lag3), stop_time="1500 ms", step_size="10 ms")
    assert (model.start_time, model.stop_time, model.step_size) == (0.0, 1.5, pytest.approx(0.01))
    assert model.evaluate(LAG3_INPUTS)["y"] == pytest.approx(lag_closed_form(1.5, t=1.5), rel=1e-12)
    default = FmuModel(fmu=str(lag3))  # DefaultExperiment: 0 to 3 s, step 0.01 s
    assert (default.start_time, default.stop_time, default.step_size) == (0.0, 3.0, 0.01)
    assert default.fmi_type == "CoSimulation"  # when the FMU offers it; model exchange when asked
    assert FmuModel(fmu=str(lag3), interface="model-exchange").fmi_type == "ModelExchange"


@pytest.mark.parametrize("options, message", [
    ({"wobble": 1}, "Lag.fmu: unknown option wobble"),
    ({"stop_time": "3 kg"}, "Lag.fmu: stop_time '3 kg' is not a time such as 10 s"),
    ({"stop_time": -1}, "Lag.fmu: stop_time must be a time above 0 s, not -1"),
    ({"stop_time": True}, "Lag.fmu: stop_time must be a time above 0 s, not True"),
    ({"step_size": 0.1}, "Lag.fmu: give options.stop_time (the FMU has no default experiment stop time)"),
    ({"stop_time": 1, "start_time": 2}, "Lag.fmu: stop_time 1 s is not after start_time 2 s"),
    ({"stop_time": 1, "step_size": 2}, "Lag.fmu: step_size 2 s is longer than the simulated time"),
    ({"stop_time": 1, "interface": "model-exchange"},
     "Lag.fmu: the FMU does not offer model-exchange (it offers co-simulation)"),
    ({"stop_time": 1, "interface": "scheduled"}, "Lag.fmu: interface must be co-simulation or model-exchange"),
    ({"stop_time": 1, "solver": "RK4"}, "Lag.fmu: solver must be CVode or Euler, not 'RK4'"),
    ({"stop_time": 1, "steady_state": 1e-6}, "Lag.fmu: steady_state is a mapping {tolerance: 1e-9}"),
    ({"stop_time": 1, "steady_state": {"tolerance": 0}}, "Lag.fmu: steady_state.tolerance must be a number above 0"),
])
def test_bad_options_are_declaration_errors_naming_them(lag, options, message):
    with pytest.raises(DeclarationError) as caught:
        FmuModel(fmu=str(lag), **options)
    assert caught.value.message.startswith(message), caught.value.message


def test_a_file_that_is_no_fmu_is_a_declaration_error(tmp_path):
    (tmp_path / "x.fmu").write_text("no zip")
    with pytest.raises(DeclarationError, match=r"x\.fmu: .* is not an FMU \(not a zip archive\)"):
        FmuModel(fmu=str(tmp_path / "x.fmu"))
    with pytest.raises(DeclarationError, match=r"y\.fmu: no such file"):
        FmuModel(fmu=str(tmp_path / "y.fmu"))


def test_steady_state_stops_where_the_outputs_stop_moving(lag):
    tolerance = 1e-9
    model = FmuModel(fmu=str(lag), stop_time=200.0, step_size=0.1, steady_state={"tolerance": tolerance})
    out = model.evaluate(LAG_INPUTS)
    # the lag's own recurrence, y_n = k u + (y_{n-1} - k u) exp(-h/tau), rate_n = (k u - y_n)/tau: the first step
    # after which neither real output (y, rate) moved by more than tolerance * max(1, |value|)
    k_u, h, tau = 1.5 * 1.5, 0.1, 2.0
    y, rate, n = 0.0, k_u / tau, 0
    while True:
        n += 1
        y_next = k_u + (y - k_u) * math.exp(-h / tau)
        rate_next = (k_u - y_next) / tau
        if abs(y_next - y) <= tolerance * max(1.0, abs(y_next)) and \
                abs(rate_next - rate) <= tolerance * max(1.0, abs(rate_next)):
            break
        y, rate = y_next, rate_next
    assert n < 2000 and out["steps"] == n
    assert out["y"] == pytest.approx(y_next, rel=1e-12) and out["y"] == pytest.approx(k_u, rel=1e-7)
    short = FmuModel(fmu=str(lag), stop_time=1.0, step_size=0.1, steady_state={"tolerance": tolerance})
    with pytest.raises(AnalysisError, match=r"Lag: FMU Lag\.fmu: no steady state by stop_time 1 s \(steady_state\.tolerance "
                                            r"1e-09\); raise stop_time"):
        short.evaluate(LAG_INPUTS)


def test_fmi3_enumerations_are_choices_and_a_failure_carries_the_fmus_log(lag3):
    model = FmuModel(fmu=str(lag3), interface="co-simulation")
    mode = model.interface["mode"]
    assert (mode.type, mode.choices, mode.default) == (ValueType.CHOICE, ("normal", "doubled"), "normal")
    assert model.interface["tau"].minimum == 0.001 and model.interface["u"].unit == "m"
    doubled = model.evaluate({**LAG3_INPUTS, "mode": "doubled"})["y"]
    direct = fmpy.simulate_fmu(str(lag3), fmi_type="CoSimulation", start_values={"u": 1.5, "mode": 2},
                               output_interval=0.01)
    assert doubled == direct["y"][-1] == pytest.approx(lag_closed_form(1.5, gain=3.0, t=3.0), rel=1e-12)
    with pytest.raises(AnalysisError) as caught:
        model.evaluate({**LAG3_INPUTS, "u": -1200.0})
    assert caught.value.message == (
        "Lag3: FMU Lag3.fmu: the simulation failed at t=0 s: fmi3ExitInitializationMode failed with status 3 (error).; "
        "the FMU's log: [error] logStatusError: u = -1200 m is beyond the actuator's range of 1000 m")
    assert model.evaluate({**LAG3_INPUTS, "mode": "doubled"})["y"] == doubled  # a fresh start after the failure


def test_an_fmi2_model_exchange_fmu_with_a_scaled_unit_and_an_enumeration(tmp_path):
    lag2 = build_lag2(tmp_path)
    model = FmuModel(fmu=str(lag2))  # model exchange, the only interface it has; 0 to 3 s from its experiment
    assert model.fmi_type == "ModelExchange"
    spec = {p.name: p for p in model.interface.parameters}
    assert (spec["y_mm"].unit, spec["y"].unit, spec["mode"].choices) == ("mm", "m", ("normal", "doubled"))
    out = model.evaluate({"tau": 2.0, "gain": 1.5, "y0": 0.1, "u": 1.5, "mode": "doubled"})
    direct = fmpy.simulate_fmu(str(lag2), start_values={"u": 1.5, "y0": 0.1, "mode": 2}, output_interval=0.01)
    assert out["y"] == direct["y"][-1] and out["y_mm"] == direct["y_mm"][-1]
    assert out["y"] == pytest.approx(lag_closed_form(1.5, gain=3.0, y0=0.1, t=3.0), rel=1e-5)  # CVode at 1e-5
    assert out["y_mm"] == pytest.approx(1000 * out["y"], rel=1e-15)


# -- the unit map (adapters/fmu/description.py), on FMI unit definitions --------------------------------------------

def base(**kw) -> types.SimpleNamespace:
    fields = dict(kg=0, m=0, s=0, A=0, K=0, mol=0, cd=0, rad=0, factor=1.0, offset=0.0)
    return types.SimpleNamespace(**{**fields, **kw})


@pytest.mark.parametrize("name, definition, expected", [
    ("m", base(m=1), "m"),
    ("mm", base(m=1, factor=0.001), "mm"),
    ("N.m", base(kg=1, m=2, s=-2), "N.m"),                      # Modelica's product (pint reads . as *)
    ("kg/m3", base(kg=1, m=-3), "kg/m**3"),                     # Modelica's exponent
    ("s-1", base(s=-1), "s**-1"),
    ("1/s", base(s=-1), "1/s"),
    ("degC", base(K=1, offset=273.15), "degC"),                 # an offset unit
    ("bar", base(kg=1, m=-1, s=-2, factor=1e5), "bar"),
    ("rpm", base(rad=1, s=-1, factor=2 * math.pi / 60), "rpm"),
    ("deg", base(rad=1, factor=math.pi / 180), "deg"),
    ("J/(kg.K)", None, "J/(kg.K)"),                             # no BaseUnit: pint's reading of the name
    ("widget", None, None),                                     # no BaseUnit and pint cannot read it: an error
    ("Wh", None, "Wh"),                                         # no BaseUnit: pint's reading of the name
    ("my_torque", base(kg=1, m=2, s=-2), "kg*m**2/s**2"),       # an unknown name, plain SI: the SI product
    ("1", None, ""), ("", None, ""),
])
def test_fmi_units_map_to_pint(name, definition, expected):
    if expected is None:
        with pytest.raises(DeclarationError, match=r"x: unit 'widget' has no pint equivalent \(pint cannot read it, and the FMU gives it no BaseUnit\)"):
            pint_unit(name, definition, who="x")
        return
    unit = pint_unit(name, definition, who="x")
    assert unit == expected
    if definition is not None and unit:  # and it means what the FMU says: value_SI = factor * value + offset
        conv = conversion(unit, "*".join(f"{a}**{getattr(definition, a)}" for a in "kg m s A K mol cd rad".split()
                                         if getattr(definition, a)))
        assert conv.scale == pytest.approx(definition.factor, rel=1e-12)
        assert conv.offset == pytest.approx(definition.offset, abs=1e-9)


@pytest.mark.parametrize("name, definition, message", [
    ("stride", base(m=1, factor=0.7), "x: unit 'stride' (BaseUnit(m=1, factor=0.7, offset=0)) has no pint "
                                      "equivalent: pint cannot read its name, and it is not a product of SI base units"),
    ("mm", base(m=1, factor=0.01), "x: unit 'mm' is defined as BaseUnit(m=1, factor=0.01, offset=0), which is not "
                                   "what pint reads 'mm' as; it has no pint equivalent"),
])
def test_units_without_a_pint_equivalent_are_errors_naming_the_variable(name, definition, message):
    with pytest.raises(DeclarationError) as caught:
        pint_unit(name, definition, who="x")
    assert caught.value.message == message
