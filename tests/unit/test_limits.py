"""Input limits: no unit, expression, YAML text or setting makes more than linear work, and caches stay bounded."""

from __future__ import annotations

import textwrap

import pytest

from loom import ExpressionError, ProjectError
from loom import _yaml, expr, units
from loom.project import MAX_ITERATIONS, MAX_MODEL_TIMEOUT, load_project
from loom.units import MAX_EXPONENT, MAX_UNIT_LENGTH, UnitError

LAUGHS = "".join(f"l{i}: &l{i} [{', '.join([f'*l{i - 1}' if i else 'lol'] * 9)}]\n" for i in range(9))
#: The nodes list l{k} of LAUGHS stands for: itself and nine of l{k-1}, so (9**(k+2) - 1) / 8.
LAUGHED = [(9 ** (k + 2) - 1) // 8 for k in range(9)]
#: The line of LAUGHS whose first alias passes MAX_ALIASED_NODES, and the list that alias names.
OVER = next(k for k in range(1, 9) if sum(9 * LAUGHED[j - 1] for j in range(1, k)) + LAUGHED[k - 1]
            > _yaml.MAX_ALIASED_NODES)


# -- units ------------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "message"), [
    ("m**9**9**9", f"unit 'm**9**9**9': exponent 387420489 is larger than {MAX_EXPONENT}"),
    ("m**65", f"unit 'm**65': exponent 65 is larger than {MAX_EXPONENT}"),
    ("m^(2*40)", f"unit 'm^(2*40)': exponent 80 is larger than {MAX_EXPONENT}"),
    ("m**m", "unit 'm**m': an exponent must be a number"),
    ("m**0", "unit 'm**0': exponent 0 leaves no unit (an empty unit is dimensionless)"),
    ("1/0", "unit '1/0': division by zero"),
    ("((10**60)**60)**60 m", "unit '((10**60)**60)**60 m': 1e+60 ** 60 is too large"),
    ("(-8)**0.5 m", "unit '(-8)**0.5 m': (-8) ** 0.5 is not a real number"),
    ("m)", "unit 'm)' does not parse"),
])
def test_a_unit_beyond_the_limits_is_refused_by_name(text, message):
    with pytest.raises(UnitError) as info:
        units.parse_unit(text)
    assert info.value.message == message


def test_a_long_unit_is_refused_before_pint_reads_it():
    text = "*".join(["m"] * 30_000)
    with pytest.raises(UnitError) as info:
        units.parse_unit(text)
    assert info.value.message == (f"unit {text[:40]!r}... is {len(text)} characters long, "
                                  f"more than {MAX_UNIT_LENGTH}")


@pytest.mark.parametrize("text", ["m**64", "m**-64", "m**2**3", "kg*m^2/s**3", "1/s", "m**(1/3)", "degC", "EUR/kg"])
def test_units_within_the_limits_still_parse(text):
    units.parse_unit(text)


def test_a_quantity_beyond_the_limits_is_refused():
    with pytest.raises(UnitError) as info:
        units.parse_quantity("9**9**9 s")
    assert info.value.message == f"quantity '9**9**9 s': exponent 387420489 is larger than {MAX_EXPONENT}"
    assert units.parse_quantity("2**10 mm") == (1024.0, "mm")


def test_the_caches_of_units_stay_bounded():
    pint_cache = units.registry._cache
    for i in range(units.CACHE_SIZE + 300):
        units.conversion(f"m**{i % 60 + 1} * s**-{i // 60 + 1}", f"mm**{i % 60 + 1} / s**{i // 60 + 1}")
    assert units.parse_unit.cache_info().currsize <= units.CACHE_SIZE
    assert units.conversion.cache_info().currsize <= units.CACHE_SIZE
    for name, baseline in units._BASELINE.items():
        assert len(getattr(pint_cache, name)) <= baseline + units.CACHE_SIZE, name
    assert units.conversion("km", "m").scale == 1000.0  # what was dropped is computed again


# -- expressions ------------------------------------------------------------------------------------------------------

def checked(text: str):
    return expr.parse(text).evaluate_quantities({"a.x": units.registry.Quantity(2.0, "m"),
                                                 "a.n": units.registry.Quantity(80.0, "")})


@pytest.mark.parametrize(("text", "message"), [
    ("a.x ** 9**9**9", f'"a.x ** 9**9**9": in a.x ** 9**9**9, the exponent inf of m ([length]) is larger than '
                       f"{MAX_EXPONENT}"),
    ("a.x ** a.n", f'"a.x ** a.n": in a.x ** a.n, the exponent 80 of m ([length]) is larger than {MAX_EXPONENT}'),
])
def test_a_quantity_raised_to_a_large_power_is_refused(text, message):
    with pytest.raises(ExpressionError) as info:
        checked(text)
    assert info.value.message == message


def test_a_constant_too_large_for_a_float_is_refused():
    with pytest.raises(ExpressionError) as info:
        expr.parse("a.x + " + "9" * 400)
    assert info.value.message == f'"a.x + {"9" * 400}": the constant {"9" * 40} is too large'


def test_a_dimensionless_power_is_only_numbers():
    assert float(expr.parse("a.n ** 9**9**9").evaluate({"a.n": 2.0})) == float("inf")


def test_a_long_deep_or_large_expression_is_refused():
    long = "+".join(["a.x"] * 1000)
    with pytest.raises(ExpressionError) as info:
        expr.parse(long)
    assert info.value.message == (f'"{long[:40]}...": the expression is {len(long)} characters long, '
                                  f"more than {expr.MAX_LENGTH}")
    deep = "-" * (expr.MAX_DEPTH + 1) + "a.x"
    with pytest.raises(ExpressionError) as info:
        expr.parse(deep)
    assert info.value.message == f'"{deep}": nested more than {expr.MAX_DEPTH} deep'
    wide = "min(" + ",".join(["1"] * expr.MAX_NODES) + ")"
    with pytest.raises(ExpressionError) as info:
        expr.parse(wide)
    assert info.value.message == f'"{wide}": more than {expr.MAX_NODES} operators and operands'
    assert expr.parse("+".join(["a.x"] * (expr.MAX_DEPTH - 1))).evaluate({"a.x": 1.0}) == expr.MAX_DEPTH - 1


# -- YAML -------------------------------------------------------------------------------------------------------------

def test_billion_laughs_are_refused_before_they_expand():
    with pytest.raises(_yaml.LimitExceeded) as info:
        _yaml.check_limits(LAUGHS)
    assert info.value.line == OVER + 1
    assert info.value.what == (f"the aliases stand for more than {_yaml.MAX_ALIASED_NODES} nodes "
                               f"(*l{OVER - 1} alone for {LAUGHED[OVER - 1]})")


@pytest.mark.parametrize(("text", "line", "what"), [
    ("[" * 100 + "]" * 100, 1, f"mappings and lists nested more than {_yaml.MAX_DEPTH} deep"),
    ("a: &x [1, *x]\n", 1, "the alias *x refers to a mapping or list that holds it"),
])
def test_deep_or_recursive_yaml_is_refused(text, line, what):
    with pytest.raises(_yaml.LimitExceeded) as info:
        _yaml.safe_load(text)
    assert (info.value.line, info.value.what) == (line, what)


def test_a_few_aliases_are_fine():
    assert _yaml.safe_load("d: &d {scale: 1}\na: *d\nb: *d\n") == {"d": {"scale": 1}, "a": {"scale": 1},
                                                                    "b": {"scale": 1}}


def write(tmp_path, text):
    path = tmp_path / "p.yaml"
    path.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return path


def test_a_project_file_of_laughs_names_the_line(tmp_path):
    path = write(tmp_path, LAUGHS)
    with pytest.raises(ProjectError) as info:
        load_project(path)
    assert info.value.message == (f"{path}:{OVER + 1}: the project file is too large: the aliases stand for more "
                                  f"than {_yaml.MAX_ALIASED_NODES} nodes (*l{OVER - 1} alone for {LAUGHED[OVER - 1]})")


@pytest.mark.parametrize(("setting", "what"), [
    ("model_timeout: '9**9**9 s'", "solver.model_timeout: '9**9**9 s' is not a time such as 30 s (quantity "
                                   f"'9**9**9 s': exponent 387420489 is larger than {MAX_EXPONENT})"),
    ("model_timeout: 1e300", f"solver.model_timeout: 1e300 is above the maximum {MAX_MODEL_TIMEOUT:g} s"),
    ("max_iterations: 100000000000000000000000",
     f"solver.max_iterations: 100000000000000000000000 is above the maximum {MAX_ITERATIONS}"),
])
def test_solver_settings_are_bounded(tmp_path, setting, what):
    path = write(tmp_path, f"""
        name: p
        models:
          a: {{address: 127.0.0.1:1}}
        solver:
          {setting}
        """)
    with pytest.raises(ProjectError) as info:
        load_project(path)
    assert info.value.message == f"{path}:5: {what}"


# -- errors on the wire -----------------------------------------------------------------------------------------------

def test_an_error_of_many_entries_lists_the_first_and_counts_the_rest():
    from loom._exceptions import MAX_LISTED, ValidationError

    problems = [f"nope.p{k}: no such parameter" for k in range(150)]
    exc = ValidationError(problems)
    assert exc.message == "; ".join(problems[:MAX_LISTED]) + f"; and {150 - MAX_LISTED} more"
    assert exc.metadata == {**{f"problem_{k}": problems[k] for k in range(MAX_LISTED)}, "more": str(150 - MAX_LISTED)}
    assert exc.problems == problems


def test_an_error_on_the_wire_stays_well_under_the_header_limit_and_comes_back_whole():
    from loom import NotFoundError, ValidationError
    from loom._exceptions import MAX_LISTED
    from loom._status import MAX_MESSAGE_BYTES, MAX_METADATA_BYTES, from_status, status_proto

    problems = [f"probe.p{k}: {'é' * 300} is not a number" for k in range(150)]
    for exc in (ValidationError(problems), NotFoundError("; ".join(problems), metadata={
            f"problem_{k}": p for k, p in enumerate(problems)})):
        status = status_proto(exc)
        assert len(status.message.encode()) <= MAX_MESSAGE_BYTES
        assert len(status.details[0].value) <= MAX_METADATA_BYTES + 200
        assert len(status.SerializeToString()) < 4096
        back = from_status(status)
        assert type(back) is type(exc)
        assert back.message.endswith(" more")
    back = from_status(status_proto(ValidationError([f"a.b{k}: bad" for k in range(150)])))
    assert back.problems == [f"a.b{k}: bad" for k in range(MAX_LISTED)] and back.more == 150 - MAX_LISTED
