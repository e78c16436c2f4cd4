"""Connection expressions: a small, safe arithmetic language over parameters.

A connection such as ``cost.pane_mass = glass.mass * 1.05`` carries an
expression.  :func:`parse` reads it with Python's :mod:`ast` (``mode="eval"``)
and accepts only a whitelist:

- number constants, and the constants ``pi`` and ``e``;
- parameter references ``model.param``;
- ``+ - * / ** %``, unary ``-`` and ``+``, parentheses;
- comparisons (``< <= > >= == !=``, chained too), ``and``, ``or``, ``not``,
  and ``a if condition else b``;
- calls of the functions in :data:`FUNCTIONS`.

Nothing is ever handed to ``eval``, ``exec`` or ``compile``: the tree is
compiled into Python closures over numpy functions, so arrays work elementwise
and scalars stay scalars.  ``min`` and ``max`` of one argument, ``sum``,
``mean`` and ``norm`` reduce an array to a number; ``min`` and ``max`` of
several arguments work elementwise.

Every value is either a number (a float or an array) or a truth value (what a
comparison gives); the two are checked apart when the expression parses, so
``a.x + (a.y > 1)`` and ``a.x if a.y else 0`` are rejected up front.

Evaluation follows numpy: ``1 / 0`` is ``inf`` and ``log(-1)`` is ``nan``,
without warnings.  :meth:`Expression.evaluate_quantities` evaluates the same
tree with pint quantities, once, when a project is bound, to check the
dimensions; it names the sub-expression whose units do not fit.

An expression is at most :data:`MAX_LENGTH` characters, :data:`MAX_NODES`
operators and operands, nested :data:`MAX_DEPTH` deep; a quantity with a unit is
raised to no power larger than :data:`loom.units.MAX_EXPONENT` (``a.x ** 100``
would give a unit no engineer writes).  Work and memory stay linear in the text.
"""

from __future__ import annotations

import ast
import difflib
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pint

from ._exceptions import ExpressionError
from .units import MAX_EXPONENT

#: The constants an expression may name.
CONSTANTS: dict[str, float] = {"pi": float(np.pi), "e": float(np.e)}

Evaluator = Callable[[Mapping[str, Any]], Any]

#: The longest expression read, in characters.
MAX_LENGTH = 2000
#: The most nodes (operators, operands, calls) of one expression.
MAX_NODES = 500
#: The deepest nesting of one expression ("-(-(-a.x))" is 4 deep).
MAX_DEPTH = 100


def _reduce_min(*args: Any) -> Any:
    return np.min(args[0]) if len(args) == 1 else functools.reduce(np.minimum, args)


def _reduce_max(*args: Any) -> Any:
    return np.max(args[0]) if len(args) == 1 else functools.reduce(np.maximum, args)


def _norm(x: Any) -> Any:
    return np.sqrt(np.sum(x * x))


@dataclass(frozen=True, slots=True)
class _Function:
    fn: Callable[..., Any]
    #: The number of arguments it takes: (fewest, most); most None for any number.
    arity: tuple[int, int | None]
    #: The form shown in error messages.
    signature: str


#: The functions an expression may call.
FUNCTIONS: dict[str, _Function] = {
    "sqrt": _Function(np.sqrt, (1, 1), "sqrt(x)"),
    "exp": _Function(np.exp, (1, 1), "exp(x)"),
    "log": _Function(np.log, (1, 1), "log(x)"),
    "log10": _Function(np.log10, (1, 1), "log10(x)"),
    "sin": _Function(np.sin, (1, 1), "sin(x)"),
    "cos": _Function(np.cos, (1, 1), "cos(x)"),
    "tan": _Function(np.tan, (1, 1), "tan(x)"),
    "asin": _Function(np.arcsin, (1, 1), "asin(x)"),
    "acos": _Function(np.arccos, (1, 1), "acos(x)"),
    "atan": _Function(np.arctan, (1, 1), "atan(x)"),
    "atan2": _Function(np.arctan2, (2, 2), "atan2(y, x)"),
    "hypot": _Function(np.hypot, (2, 2), "hypot(x, y)"),
    "abs": _Function(np.abs, (1, 1), "abs(x)"),
    "floor": _Function(np.floor, (1, 1), "floor(x)"),
    "ceil": _Function(np.ceil, (1, 1), "ceil(x)"),
    "clip": _Function(np.clip, (3, 3), "clip(x, low, high)"),
    "min": _Function(_reduce_min, (1, None), "min(x) or min(a, b, ...)"),
    "max": _Function(_reduce_max, (1, None), "max(x) or max(a, b, ...)"),
    "sum": _Function(np.sum, (1, 1), "sum(x)"),
    "mean": _Function(np.mean, (1, 1), "mean(x)"),
    "norm": _Function(_norm, (1, 1), "norm(x)"),
}

_BINARY: dict[type[ast.operator], tuple[Callable[[Any, Any], Any], str]] = {
    ast.Add: (np.add, "+"),
    ast.Sub: (np.subtract, "-"),
    ast.Mult: (np.multiply, "*"),
    ast.Div: (np.divide, "/"),
    ast.Pow: (np.power, "**"),
    ast.Mod: (np.mod, "%"),
}
_OPERATOR_TEXT: dict[type[ast.AST], str] = {
    ast.FloorDiv: "//", ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>",
    ast.BitOr: "|", ast.BitXor: "^", ast.BitAnd: "&", ast.Invert: "~",
}
_UNARY: dict[type[ast.unaryop], Callable[[Any], Any]] = {ast.USub: np.negative, ast.UAdd: np.positive}
_COMPARE: dict[type[ast.cmpop], Callable[[Any, Any], Any]] = {
    ast.Lt: np.less, ast.LtE: np.less_equal, ast.Gt: np.greater, ast.GtE: np.greater_equal,
    ast.Eq: np.equal, ast.NotEq: np.not_equal,
}
_COMPARE_TEXT: dict[type[ast.cmpop], str] = {
    ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in",
}
#: What the user wrote, in words, for constructs outside the whitelist.
_CONSTRUCTS: dict[type[ast.AST], str] = {
    ast.Subscript: "subscripts are", ast.Slice: "slices are", ast.List: "lists are", ast.Tuple: "tuples are",
    ast.Set: "sets are", ast.Dict: "dicts are", ast.ListComp: "comprehensions are",
    ast.SetComp: "comprehensions are", ast.DictComp: "comprehensions are", ast.GeneratorExp: "comprehensions are",
    ast.Lambda: "lambdas are", ast.NamedExpr: "assignments (:=) are", ast.JoinedStr: "f-strings are",
    ast.Await: "await is", ast.Yield: "yield is", ast.YieldFrom: "yield is", ast.Starred: "starred arguments are",
}

NUMBER, TRUTH = "number", "truth value"


def _safe_float(x: Any) -> Any:
    # Python ints would make ** exact (and unbounded); values are reals here.
    return float(x) if type(x) is int else x


@dataclass(frozen=True, slots=True)
class _Node:
    """One compiled node: how to evaluate it, what it gives, and its source text."""

    evaluate: Evaluator
    kind: str
    text: str


class Expression:
    """A parsed connection expression; build it with :func:`parse`."""

    __slots__ = ("_checked", "_plain", "is_truth", "references", "text")

    def __init__(self, text: str, plain: _Node, checked: _Node, references: tuple[str, ...]) -> None:
        #: The expression as written (stripped of surrounding blanks).
        self.text = text
        #: The "model.param" paths it reads, in order of first appearance.
        self.references = references
        #: Whether it gives a truth value (a comparison) rather than a number.
        self.is_truth = plain.kind == TRUTH
        self._plain = plain.evaluate
        self._checked = checked.evaluate

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, values: Mapping[str, Any]) -> Any:
        """The value for ``values`` ("model.param" -> float or numpy array).

        Scalars give a numpy scalar, arrays an array (elementwise), comparisons
        a numpy bool or bool array.  A missing reference is an ExpressionError.
        """
        with np.errstate(all="ignore"):
            try:
                return self._plain(values)
            except KeyError as exc:
                raise ExpressionError(f"{self._quoted}: no value for {exc.args[0]}") from None

    def evaluate_quantities(self, values: Mapping[str, Any]) -> Any:
        """The value for pint quantities (or plain numbers): the dimension check.

        Raises ExpressionError naming the sub-expression whose units or shapes
        do not fit, e.g. ``"a.m + a.l": in a.m + a.l, kg ([mass]) and m ([length])
        do not match``.
        """
        with np.errstate(all="ignore"):
            try:
                return self._checked(values)
            except KeyError as exc:
                raise ExpressionError(f"{self._quoted}: no value for {exc.args[0]}") from None

    @property
    def _quoted(self) -> str:
        return f'"{self.text}"'


def parse(text: str) -> Expression:
    """Parse ``text``; ExpressionError naming the expression and what is wrong."""
    stripped = text.strip()
    quoted = f'"{stripped}"'
    if not stripped:
        raise ExpressionError('"": the expression is empty')
    if len(stripped) > MAX_LENGTH:
        raise ExpressionError(f'"{stripped[:40]}...": the expression is {len(stripped)} characters long, '
                              f"more than {MAX_LENGTH}")
    try:
        tree = ast.parse(stripped, mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"{quoted}: does not parse ({exc.msg} at column {_column(stripped, exc)})") from None
    except (RecursionError, MemoryError):  # Python's parser gives up on deep nesting
        raise ExpressionError(f"{quoted}: nested more than {MAX_DEPTH} deep") from None
    _check_size(tree.body, quoted)
    references: dict[str, tuple[int, int]] = {}
    plain = _Compiler(stripped, references, checked=False).compile(tree.body)
    checked = _Compiler(stripped, {}, checked=True).compile(tree.body)
    ordered = tuple(sorted(references, key=references.__getitem__))
    return Expression(stripped, plain, checked, ordered)


def _check_size(root: ast.AST, quoted: str) -> None:
    """ExpressionError if the tree has more than MAX_NODES nodes or is nested more than MAX_DEPTH deep."""
    stack, count = [(root, 1)], 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if depth > MAX_DEPTH:
            raise ExpressionError(f"{quoted}: nested more than {MAX_DEPTH} deep")
        if count > MAX_NODES:
            raise ExpressionError(f"{quoted}: more than {MAX_NODES} operators and operands")
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node)
                     if not isinstance(child, (ast.expr_context, ast.operator, ast.unaryop, ast.cmpop, ast.boolop)))


def _column(text: str, exc: SyntaxError) -> int:
    """The 1-based column of a syntax error in the whole text (the end if Python says none)."""
    lines = text.split("\n")
    lineno = min(max(exc.lineno or 1, 1), len(lines))
    offset = exc.offset or 0
    before = sum(len(line) + 1 for line in lines[:lineno - 1])
    if offset < 1 or offset > len(lines[lineno - 1]):
        return before + len(lines[lineno - 1]) if lineno == len(lines) else before + max(offset, 1)
    return before + offset


class _Compiler:
    """Turns a whitelisted AST into closures; ``checked`` adds dimension checks per node."""

    def __init__(self, text: str, references: dict[str, tuple[int, int]], *, checked: bool) -> None:
        self.text = text
        self.quoted = f'"{text}"'
        self.references = references
        self.checked = checked

    def fail(self, what: str) -> ExpressionError:
        return ExpressionError(f"{self.quoted}: {what}")

    def segment(self, node: ast.AST) -> str:
        return ast.get_source_segment(self.text, node) or ast.unparse(node)

    def compile(self, node: ast.AST) -> _Node:
        method = getattr(self, f"_{type(node).__name__}", None)
        if method is None:
            what = _CONSTRUCTS.get(type(node), f"{type(node).__name__} is")
            raise self.fail(f"{what} not allowed")
        return method(node)

    def expect(self, node: ast.AST, kind: str, user: str) -> _Node:
        """Compile ``node`` and check that it gives ``kind``, which ``user`` takes."""
        compiled = self.compile(node)
        if compiled.kind != kind:
            if kind == NUMBER:
                raise self.fail(f"{compiled.text} is a comparison, but {user} takes numbers")
            raise self.fail(f"{compiled.text} is a number, but {user} takes a comparison")
        return compiled

    def wrap(self, node: ast.AST, fn: Callable[..., Any], args: list[_Node], kind: str = NUMBER,
             describe: Callable[[list[Any], Exception], str] | None = None) -> _Node:
        """A node applying ``fn`` to the values of ``args``."""
        text = self.segment(node)
        evaluators = [a.evaluate for a in args]
        if not self.checked:
            if len(evaluators) == 1:
                (a,) = evaluators
                return _Node(lambda v: fn(a(v)), kind, text)
            if len(evaluators) == 2:
                a, b = evaluators
                return _Node(lambda v: fn(a(v), b(v)), kind, text)
            return _Node(lambda v: fn(*[e(v) for e in evaluators]), kind, text)
        explain = describe or _mismatch

        def checked(values: Mapping[str, Any]) -> Any:
            operands = [e(values) for e in evaluators]
            try:
                return fn(*operands)
            except (pint.errors.PintError, ValueError) as exc:
                raise self.fail(f"in {text}, {explain(operands, exc)}") from None
            except ArithmeticError:  # pint computes some results with Python floats, which overflow
                raise self.fail(f"in {text}, the result is too large") from None

        return _Node(checked, kind, text)

    # -- leaves ------------------------------------------------------------------
    def _Constant(self, node: ast.Constant) -> _Node:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(f"the constant {self.segment(node)} is not a number")
        try:
            number = float(value)
        except OverflowError:
            raise self.fail(f"the constant {self.segment(node)[:40]} is too large") from None
        return _Node(lambda v: number, NUMBER, self.segment(node))

    def _Name(self, node: ast.Name) -> _Node:
        if node.id in CONSTANTS:
            number = CONSTANTS[node.id]
            return _Node(lambda v: number, NUMBER, node.id)
        hint = difflib.get_close_matches(node.id, CONSTANTS, n=1)
        raise self.fail(
            f"unknown name {node.id} (a parameter is written model.param"
            + (f"; did you mean {hint[0]}?)" if hint else ")")
        )

    def _Attribute(self, node: ast.Attribute) -> _Node:
        if not isinstance(node.value, ast.Name):
            raise self.fail(f"{self.segment(node)} is not a parameter reference (write model.param)")
        path = f"{node.value.id}.{node.attr}"
        self.references.setdefault(path, (node.lineno, node.col_offset))
        return _Node(lambda v: _safe_float(v[path]), NUMBER, path)

    # -- operators ---------------------------------------------------------------
    def _BinOp(self, node: ast.BinOp) -> _Node:
        op = _BINARY.get(type(node.op))
        if op is None:
            raise self.fail(f'operator "{_operator_text(node.op)}" is not allowed')
        fn, symbol = op
        left = self.expect(node.left, NUMBER, symbol)
        right = self.expect(node.right, NUMBER, symbol)
        if symbol != "**":
            return self.wrap(node, fn, [left, right])
        return self.wrap(node, _checked_power if self.checked else fn, [left, right], describe=_exponent_problem)

    def _UnaryOp(self, node: ast.UnaryOp) -> _Node:
        if isinstance(node.op, ast.Not):
            operand = self.expect(node.operand, TRUTH, "not")
            return self.wrap(node, np.logical_not, [operand], TRUTH)
        fn = _UNARY.get(type(node.op))
        if fn is None:
            raise self.fail(f'operator "{_operator_text(node.op)}" is not allowed')
        operand = self.expect(node.operand, NUMBER, "unary -" if fn is np.negative else "unary +")
        return self.wrap(node, fn, [operand])

    def _Compare(self, node: ast.Compare) -> _Node:
        operands = [self.expect(node.left, NUMBER, "a comparison")]
        fns = []
        for op, right in zip(node.ops, node.comparators):
            fn = _COMPARE.get(type(op))
            if fn is None:
                raise self.fail(f'operator "{_COMPARE_TEXT.get(type(op), type(op).__name__)}" is not allowed')
            fns.append(fn)
            operands.append(self.expect(right, NUMBER, "a comparison"))
        if len(fns) == 1:
            return self.wrap(node, fns[0], operands, TRUTH)

        def chain(*values: Any) -> Any:
            result = fns[0](values[0], values[1])
            for i, fn in enumerate(fns[1:], start=1):
                result = np.logical_and(result, fn(values[i], values[i + 1]))
            return result

        return self.wrap(node, chain, operands, TRUTH)

    def _BoolOp(self, node: ast.BoolOp) -> _Node:
        word = "and" if isinstance(node.op, ast.And) else "or"
        operands = [self.expect(v, TRUTH, word) for v in node.values]
        fn = np.logical_and if word == "and" else np.logical_or
        return self.wrap(node, lambda *values: functools.reduce(fn, values), operands, TRUTH)

    def _IfExp(self, node: ast.IfExp) -> _Node:
        test = self.expect(node.test, TRUTH, "the condition of if-else")
        body, orelse = self.compile(node.body), self.compile(node.orelse)
        if body.kind != orelse.kind:
            raise self.fail(f"the branches of {self.segment(node)} give a {body.kind} and a {orelse.kind}")
        if self.checked:
            # Both branches are evaluated so that both are checked; np.where checks they fit.
            return self.wrap(node, np.where, [test, body, orelse], body.kind, describe=_branch_mismatch)
        c, a, b = test.evaluate, body.evaluate, orelse.evaluate

        def choose(values: Mapping[str, Any]) -> Any:
            condition = c(values)
            if np.ndim(condition) == 0:
                return a(values) if condition else b(values)
            return np.where(condition, a(values), b(values))

        return _Node(choose, body.kind, self.segment(node))

    def _Call(self, node: ast.Call) -> _Node:
        name = self.segment(node.func)
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            hint = difflib.get_close_matches(name, FUNCTIONS, n=1)
            raise self.fail(f"function {name} is not allowed" + (f" (did you mean {hint[0]}?)" if hint else ""))
        function = FUNCTIONS[node.func.id]
        if node.keywords:
            raise self.fail(f"{name} takes no keyword arguments")
        fewest, most = function.arity
        count = len(node.args)
        if count < fewest or (most is not None and count > most):
            raise self.fail(f"{function.signature} takes {_arguments(fewest, most)}, got {count}")
        args = [self.expect(a, NUMBER, name) for a in node.args]
        return self.wrap(node, function.fn, args)


def _operator_text(op: ast.AST) -> str:
    return _OPERATOR_TEXT.get(type(op), type(op).__name__)


def _arguments(fewest: int, most: int | None) -> str:
    if most is None:
        return f"at least {fewest} argument{'s' if fewest > 1 else ''}"
    return f"{fewest} argument{'s' if fewest > 1 else ''}"


def _units(value: Any) -> str:
    """A value's unit and dimension for messages: "kg ([mass])", "dimensionless"."""
    units = getattr(value, "units", None)
    if units is None or str(units) == "dimensionless":
        return "dimensionless"
    dims = units.dimensionality
    return f"{units:~} ({dims})" if dims else f"{units:~} (dimensionless)"


def _shape(value: Any) -> str:
    shape = np.shape(getattr(value, "magnitude", value))
    return "x".join(map(str, shape)) or "scalar"


def _mismatch(operands: list[Any], exc: Exception) -> str:
    if isinstance(exc, pint.errors.DimensionalityError):
        seen: list[str] = []
        for value in operands:
            unit = _units(value)
            if unit not in seen:
                seen.append(unit)
        if len(seen) == 1:
            return f"the argument must be dimensionless, not {seen[0]}"
        return f"{' and '.join(seen)} do not match"
    if isinstance(exc, ValueError) and "broadcast" in str(exc):
        return f"shapes {' and '.join(_shape(v) for v in operands)} do not fit together"
    return str(exc)


def _checked_power(base: Any, exponent: Any) -> Any:
    """``base ** exponent`` for the dimension check: ValueError if a base with a unit meets a large exponent."""
    units = getattr(base, "units", None)
    if units is not None and units.dimensionality:
        power = np.asarray(getattr(exponent, "magnitude", exponent), dtype=float)
        if not np.isfinite(power).all() or np.abs(power).max(initial=0) > MAX_EXPONENT:
            shown = f"{float(power):g}" if power.ndim == 0 else "of the array"
            raise ValueError(f"the exponent {shown} of {_units(base)} is larger than {MAX_EXPONENT}")
    return np.power(base, exponent)


def _exponent_problem(operands: list[Any], exc: Exception) -> str:
    if isinstance(exc, pint.errors.DimensionalityError) and getattr(operands[1], "dimensionality", None):
        return f"the exponent must be dimensionless, not {_units(operands[1])}"
    if isinstance(exc, pint.errors.DimensionalityError):
        return f"{_units(operands[0])} can only be raised to a single number, not an array"
    return _mismatch(operands, exc)


def _branch_mismatch(operands: list[Any], exc: Exception) -> str:
    return _mismatch(operands[1:], exc).replace(" do not match", " do not match between the branches")
