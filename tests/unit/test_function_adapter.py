"""Function models: declarations checked against the signature, results named by output."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from loom import AnalysisError, Blob, DeclarationError, Model, ModelError, ValueType
from loom.function import FunctionModelBuilder, func_model


def pane(width, height, thickness=4.0):
    """A flat glass pane.

    Its area and mass from its size and thickness.
    """
    area = width * height
    return area, area * thickness * 2.5


Pane = (func_model(pane, name="Pane")
        .input("width", unit="m", default=0.8, minimum=0.1)
        .input("height", unit="m", default=0.5)
        .input("thickness", unit="mm", minimum=2, maximum=12)
        .output("area", unit="m**2", depends_on=["width", "height"])
        .output("mass", unit="kg")
        .build())


def area_only(width, height):
    return width * height


def by_name(width, height):
    return {"mass": width * height * 10.0, "area": width * height}


def fails(width):
    if width > 1:
        raise AnalysisError("Fails", f"Fails.width: {width} m is too wide to temper")
    return width


def builder(func=pane) -> FunctionModelBuilder:
    return func_model(func, name="Pane").input("width").input("height")


# -- the built class -----------------------------------------------------------------
def test_a_function_becomes_a_model_with_its_declared_interface():
    model = Pane()
    assert isinstance(model, Model)
    iface = model.interface
    assert (iface.name, iface.version) == ("Pane", "1")
    assert iface.description == "A flat glass pane."
    assert [(p.name, p.unit, p.is_input) for p in iface.parameters] == [
        ("width", "m", True), ("height", "m", True), ("thickness", "mm", True),
        ("area", "m**2", False), ("mass", "kg", False)]
    assert iface["width"].default == 0.8 and iface["width"].minimum == 0.1
    assert iface["height"].default == 0.5
    assert iface["thickness"].default == 4.0
    assert (iface["thickness"].minimum, iface["thickness"].maximum) == (2.0, 12.0)
    assert iface.depends_on("area") == ("width", "height")
    assert iface.depends_on("mass") == ("width", "height", "thickness")


def test_a_tuple_result_is_named_in_declared_order():
    assert Pane().evaluate({"width": 1.0, "height": 0.5, "thickness": 4.0}) == {"area": 0.5, "mass": 5.0}


def test_missing_inputs_take_their_defaults():
    assert Pane().evaluate({}) == pytest.approx({"area": 0.4, "mass": 4.0})


def test_a_single_output_is_the_returned_value():
    Area = func_model(area_only).input("width").input("height").output("area").build()
    assert Area().evaluate({"width": 2.0, "height": 3.0}) == {"area": 6.0}
    assert Area().interface.name == "area_only"


def test_a_single_array_output_may_be_returned_as_a_tuple():
    Corners = func_model(lambda width: (0.0, width), name="Corners").input("width").output(
        "corners", type=ValueType.ARRAY).build()
    assert Corners().evaluate({"width": 2.0}) == {"corners": (0.0, 2.0)}


def test_a_dict_result_is_taken_by_output_name():
    Sized = func_model(by_name).input("width").input("height").output("area").output("mass").build()
    assert Sized().evaluate({"width": 2.0, "height": 3.0}) == {"area": 6.0, "mass": 60.0}


def test_an_analysis_error_passes_through_untouched():
    Fails = func_model(fails, name="Fails").input("width").output("width_out").build()
    with pytest.raises(AnalysisError) as exc:
        Fails().evaluate({"width": 2.0})
    assert exc.value.message == "Fails.width: 2.0 m is too wide to temper"
    assert type(exc.value) is AnalysisError


def test_other_exceptions_of_the_function_propagate_as_they_are():
    Divide = func_model(lambda x: 1 / x, name="Divide").input("x").output("y").build()
    with pytest.raises(ZeroDivisionError):
        Divide().evaluate({"x": 0.0})


def test_the_built_class_is_importable_by_module_and_name():
    module = importlib.import_module(Pane.__module__)
    assert Pane.__module__ == __name__
    assert getattr(module, Pane.__qualname__) is Pane
    assert Pane.__name__ == "Pane"
    assert Pane.function is pane


def test_the_module_of_the_built_class_can_be_given():
    Other = builder().output("area").output("mass").build(module="loom.models.glass")
    assert Other.__module__ == "loom.models.glass"


def test_types_are_inferred_from_defaults_unless_given():
    def shaped(n=3, flag=False, label="door", points=(0.0, 1.0), mesh=Blob("model/stl", b"x"), kind="a", r=2):
        return n

    Shaped = (func_model(shaped).input("n", type=ValueType.INTEGER).input("flag").input("label")
              .input("points").input("mesh").input("kind", choices=["a", "b"]).input("r").output("out").build())
    iface = Shaped().interface
    assert {p.name: p.type for p in iface.inputs} == {
        "n": ValueType.INTEGER, "flag": ValueType.BOOLEAN, "label": ValueType.TEXT, "points": ValueType.ARRAY,
        "mesh": ValueType.BLOB, "kind": ValueType.CHOICE, "r": ValueType.REAL}
    assert np.array_equal(iface["points"].default, [0.0, 1.0])
    assert iface["r"].default == 2.0 and type(iface["r"].default) is float


def test_an_undeclared_argument_with_a_default_stays_a_constant_that_options_can_set():
    def glass(area, density=2500.0):
        return area * density

    Glass = func_model(glass).input("area").output("mass").build()
    assert [p.name for p in Glass().interface.inputs] == ["area"]
    assert Glass().evaluate({"area": 2.0}) == {"mass": 5000.0}
    assert Glass(density=2600.0).evaluate({"area": 2.0}) == {"mass": 5200.0}
    with pytest.raises(DeclarationError) as exc:
        Glass(colour="green")
    assert exc.value.message == "glass: option 'colour' is not an argument of glass()"
    with pytest.raises(DeclarationError) as exc:
        Glass(area=1.0)
    assert exc.value.message == "glass: option 'area' is an input; set it through the project instead"


def test_positional_only_and_keyword_only_arguments_are_passed_correctly():
    def mixed(a, b=10.0, /, c=0.0, *, d):
        return a + b + c + d

    Mixed = func_model(mixed).input("a").input("c").input("d").output("sum").build()
    assert Mixed().evaluate({"a": 1.0, "c": 100.0, "d": 1000.0}) == {"sum": 1111.0}


def test_the_builder_can_be_extended_after_a_build_without_changing_the_built_class():
    b = func_model(area_only).input("width").input("height").output("area")
    First = b.build()
    b.output("perimeter")
    assert [o.name for o in First().interface.outputs] == ["area"]


# -- declaration errors --------------------------------------------------------------
def test_an_input_the_function_does_not_take_is_refused():
    with pytest.raises(DeclarationError) as exc:
        func_model(pane).input("depth")
    assert exc.value.message == "pane: declares input 'depth', but pane() takes no argument 'depth'"


def test_an_argument_without_a_declaration_or_default_is_refused():
    with pytest.raises(DeclarationError) as exc:
        func_model(pane).input("width").output("area").output("mass").build()
    assert exc.value.message == "pane: pane() takes argument 'height' without a default, but declares no input 'height'"


def test_an_input_declared_twice_is_refused():
    with pytest.raises(DeclarationError) as exc:
        func_model(pane).input("width").input("width", unit="mm")
    assert exc.value.message == "pane: declares input 'width' twice"


def test_an_output_declared_twice_is_refused():
    with pytest.raises(DeclarationError) as exc:
        builder().output("area").output("area")
    assert exc.value.message == "pane: declares output 'area' twice"


def test_an_output_with_the_name_of_an_input_is_refused():
    with pytest.raises(DeclarationError) as exc:
        builder().output("width")
    assert exc.value.message == "pane: declares output 'width', but 'width' is already an input"

    def g(area):
        return area

    with pytest.raises(DeclarationError) as exc:
        func_model(g).output("area").input("area")
    assert exc.value.message == "g: declares input 'area', but 'area' is already an output"


@pytest.mark.parametrize(("source", "message"), [
    ("def f(width, *sizes):\n    return width", "f: f() takes *sizes; a function model passes every input by "
                                                  "name, so declare each as an argument"),
    ("def f(width, **extra):\n    return width", "f: f() takes **extra; a function model passes every input by "
                                                   "name, so declare each as an argument"),
])
def test_star_args_and_star_star_kwargs_are_refused(source, message):
    namespace: dict = {}
    exec(source, namespace)
    with pytest.raises(DeclarationError) as exc:
        func_model(namespace["f"])
    assert exc.value.message == message


def test_depends_on_an_unknown_input_is_refused():
    with pytest.raises(DeclarationError) as exc:
        builder().output("area", depends_on=["width", "depth"]).output("mass").build()
    assert exc.value.message == "pane: output 'area' depends on 'depth', which is not a declared input"
    with pytest.raises(DeclarationError) as exc:
        builder().output("area", depends_on=["depth", "thickness"]).output("mass").build()
    assert exc.value.message == "pane: output 'area' depends on 'depth', 'thickness', which are not declared inputs"


def test_depends_on_given_as_a_string_is_refused():
    with pytest.raises(DeclarationError) as exc:
        builder().output("area", depends_on="width")
    assert exc.value.message == "pane: output 'area' depends_on must be a list of input names, not the string 'width'"


def test_a_model_without_outputs_is_refused():
    with pytest.raises(DeclarationError) as exc:
        builder().build()
    assert exc.value.message == "pane: declares no outputs; declare each value pane() returns with .output()"


def test_something_that_is_not_a_function_is_refused():
    with pytest.raises(DeclarationError) as exc:
        func_model(42)  # type: ignore[arg-type]
    assert exc.value.message == "func_model: 42 is not a function"


def test_the_models_own_checks_run_at_build():
    with pytest.raises(DeclarationError) as exc:
        func_model(pane, name="Pane").input("width", unit="bananas").input("height") \
            .output("area").output("mass").build()
    assert exc.value.message == "Pane.width: unknown unit 'bananas'"

    def lattice(points):
        return points

    with pytest.raises(DeclarationError) as exc:
        func_model(lattice).input("points", type=ValueType.ARRAY).output("moved").build()
    assert exc.value.message == "lattice.points: an input of type ARRAY needs a default"


# -- result errors -------------------------------------------------------------------
def test_returning_too_many_values_is_a_model_error():
    Wrong = builder(lambda width, height: (1.0, 2.0, 3.0)).output("area").output("mass").build()
    with pytest.raises(ModelError) as exc:
        Wrong().evaluate({"width": 1.0, "height": 1.0})
    assert exc.value.message == "Pane: <lambda>() returned 3 values, but the model declares 2 outputs (area, mass)"
    assert exc.value.model == "Pane"
    assert type(exc.value) is ModelError


def test_returning_one_value_for_several_outputs_is_a_model_error():
    Wrong = builder(area_only).output("area").output("mass").build()
    with pytest.raises(ModelError) as exc:
        Wrong().evaluate({"width": 1.0, "height": 1.0})
    assert exc.value.message == ("Pane: area_only() returned a float, but the model declares 2 outputs (area, mass); "
                                 "return a tuple in that order or a dict by name")
    Listing = builder(lambda width, height: [1.0, 2.0]).output("area").output("mass").build()
    with pytest.raises(ModelError, match=r"^Pane: <lambda>\(\) returned a list, but"):
        Listing().evaluate({})
    Nothing = builder(lambda width, height: None).output("area").output("mass").build()
    with pytest.raises(ModelError, match=r"^Pane: <lambda>\(\) returned None, but"):
        Nothing().evaluate({})


def test_a_dict_with_missing_or_unknown_keys_is_a_model_error():
    Missing = builder(lambda width, height: {"area": 1.0}).output("area").output("mass").build()
    with pytest.raises(ModelError) as exc:
        Missing().evaluate({})
    assert exc.value.message == "Pane: <lambda>() returned a dict without 'mass'; the model declares outputs area, mass"
    Both = builder(lambda width, height: {"area": 1.0, "volume": 2.0, 3: 4}).output("area").output("mass").build()
    with pytest.raises(ModelError) as exc:
        Both().evaluate({})
    assert exc.value.message == ("Pane: <lambda>() returned a dict without 'mass' and with unknown 'volume', 3; "
                                 "the model declares outputs area, mass")
    Single = builder(lambda width, height: {"areas": 1.0}).output("area").build()
    with pytest.raises(ModelError) as exc:
        Single().evaluate({})
    assert exc.value.message == ("Pane: <lambda>() returned a dict without 'area' and with unknown 'areas'; "
                                 "the model declares outputs area")


def test_a_model_named_like_its_function_still_prefixes_its_errors():
    Wrong = func_model(area_only).input("width").input("height").output("a").output("b").build()
    with pytest.raises(ModelError) as exc:
        Wrong().evaluate({})
    assert exc.value.message.startswith("area_only: area_only() returned a float, but")
