"""The project file: which models, how they are connected, how the solver runs.

A project file is YAML (docs/project-file.md is its reference)::

    name: door
    models:
      form:  {run: loom.models.form:DoorForm}
      glass: {address: 127.0.0.1:50071}
    connections:
      - glass.b_pillar_height <- form.b_pillar_height
      - cost.pane_mass = glass.mass * 1.05
    solver: {tolerance: 1e-10, model_timeout: 30 s}

It is read in two phases, and both raise :class:`loom.ProjectError` naming the
file and the line of the offending YAML node:

1. :func:`load_project` checks everything that needs no model: the YAML, the
   keys, the model entries, the connection syntax, the expressions, the solver
   settings, that every connection names declared models and that no input has
   two sources.
2. :func:`bind` checks the project against the models' real interfaces —
   parameters exist, causality, types, dimensions — and works out each
   connection's unit conversion once, so that :meth:`BoundConnection.compute`
   runs on plain floats and arrays without pint.
"""

from __future__ import annotations

import keyword
import math
import re
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pint
import yaml
import yaml.nodes

from . import expr as _expr
from ._exceptions import ExpressionError, NotFoundError, ProjectError, ValidationError
from .access import Security, parse_security
from ._yaml import YamlReader, read_text
from ._yaml import hint as _hint
from ._yaml import line as _line
from .graph import ModelGraph
from .paths import is_path, parse_path, split_path
from .types import Interface, ParameterSpec, ValueType
from .units import Conversion, UnitError, conversion, dimensionality, format_unit, parse_quantity, parse_unit, registry

#: Loop convergence: the relative residual below which a loop has converged.
DEFAULT_TOLERANCE = 1e-8
#: The most sweeps of a loop before it counts as not converging.
DEFAULT_MAX_ITERATIONS = 50
#: Whether loops use Aitken's dynamic relaxation.
DEFAULT_AITKEN = False
#: The upper bound of the Aitken relaxation factor.
DEFAULT_MAX_RELAXATION = 1.0
#: How long one model evaluation may take, in seconds.
DEFAULT_MODEL_TIMEOUT = 30.0
#: The most sweeps a project may allow a loop (int32 on the wire; each sweep evaluates every model of the loop).
MAX_ITERATIONS = 100_000
#: The longest model timeout a project may set, in seconds (one day).
MAX_MODEL_TIMEOUT = 86_400.0
#: The state folder (the journal), relative to the project file.
DEFAULT_STATE_DIR = ".loom/state"

_TOP_KEYS = ("name", "models", "connections", "solver", "security")
_MODEL_KEYS = ("run", "address", "options", "replicas", "philote")
#: The keys of a model entry ``fmu: path/to/model.fmu`` (in place of run or address).
_FMU_KEYS = ("fmu", "options", "replicas")
#: The class that hosts a model entry ``fmu: path/to/model.fmu`` (adapters/fmu; the FMU's path is its option ``fmu``).
FMU_RUN = "loom.adapters.fmu:FmuModel"
#: The model class that ``philote: host:port`` hosts (adapters/philote; docs/interop.md).
PHILOTE_RUN = "loom.adapters.philote.model:PhiloteDiscipline"
#: An address with this prefix is resolved by gRPC and balanced over every address the name has (round_robin).
DNS_SCHEME = "dns:///"
#: Most processes `loom up` starts for one model.
MAX_REPLICAS = 32
_SOLVER_KEYS = ("tolerance", "max_iterations", "aitken", "max_relaxation", "model_timeout", "state")
_DOTTED = r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*"
_RUN = re.compile(rf"^{_DOTTED}:{_DOTTED}$")
_CONNECTION = re.compile(r"^(?P<target>[^\s<=]+)\s*(?P<op><-|=(?!=))\s*(?P<rest>.*)$", re.DOTALL)


@dataclass(frozen=True, slots=True, kw_only=True)
class SolverSettings:
    """How the solver iterates loops and waits for models."""

    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    aitken: bool = DEFAULT_AITKEN
    max_relaxation: float = DEFAULT_MAX_RELAXATION
    #: Seconds.
    model_timeout: float = DEFAULT_MODEL_TIMEOUT


@dataclass(frozen=True, slots=True)
class ModelDecl:
    """A model entry: a class to host (``run``) or a served model (``address``), not both."""

    name: str
    #: "package.module:Class", hosted by ``loom up`` in its own process.
    run: str | None
    #: "host:port" of a model served elsewhere.
    address: str | None
    #: Keyword arguments for the class constructor (``run`` only).
    options: Mapping[str, Any] = field(default_factory=dict)
    #: The line of the model's name in the project file.
    line: int = 0
    #: How many processes ``loom up`` starts for it (``run`` only); the solver spreads calls over them.
    replicas: int = 1
    #: An FMU entry's file, absolute (then ``run`` is FMU_RUN and ``options["fmu"]`` this path); else None.
    fmu: str | None = None

    @property
    def module(self) -> str:
        """The module part of ``run``; "" for a served model."""
        return self.run.partition(":")[0] if self.run else ""

    @property
    def class_name(self) -> str:
        """The class part of ``run``; "" for a served model."""
        return self.run.partition(":")[2] if self.run else ""


@dataclass(frozen=True, slots=True)
class ConnectionDecl:
    """A connection as written: ``target <- source`` or ``target = expression``."""

    target: str
    #: The one source of a plain connection, or the parameters the expression reads.
    sources: tuple[str, ...]
    #: The expression, or None for a plain connection.
    expression_text: str | None
    line: int = 0

    @property
    def is_plain(self) -> bool:
        return self.expression_text is None

    @property
    def text(self) -> str:
        """The connection in its canonical form."""
        if self.expression_text is None:
            return f"{self.target} <- {self.sources[0]}"
        return f"{self.target} = {self.expression_text}"


@dataclass(frozen=True)
class Project:
    """A loaded project file, checked as far as it can be without the models."""

    name: str
    #: The project file, absolute.
    path: Path
    models: dict[str, ModelDecl]
    connections: list[ConnectionDecl]
    settings: SolverSettings
    #: The state folder (the journal), absolute.
    state_dir: Path
    #: The file as given to :func:`load_project`, for messages.
    file: str = ""
    #: Who may do what (the ``security:`` section); None: an unsecured project, loopback only.
    security: Security | None = None

    @property
    def security_dir(self) -> Path | None:
        """The folder of the CA, certificates and tokens: ``security.dir``, else ``security/`` in the state folder."""
        if self.security is None:
            return None
        return self.security.dir or self.state_dir / "security"


# -- phase 1: load ------------------------------------------------------------------------------------------------

def load_project(path: str | Path) -> Project:
    """Read and check a project file; ProjectError(file, line, what) on the first problem."""
    return _Loader(str(path), Path(path).resolve()).load(read_text(path, "project file"))


class _Loader(YamlReader):
    """Phase 1, over the composed YAML node tree (which keeps line numbers)."""

    def __init__(self, file: str, path: Path) -> None:
        super().__init__(file)
        self.path = path

    def load(self, text: str) -> Project:
        root = self.compose(text, "project file")
        if not isinstance(root, yaml.MappingNode):
            raise self.error(root, "a project file is a mapping with name, models, connections and solver")
        top = self.mapping(root, "", _TOP_KEYS, required=("name", "models"))

        name_node = top["name"][1]
        name = self.text(name_node, "name")
        models = self.models(top["models"][1])
        connections = self.connections(top["connections"][1], models) if "connections" in top else []
        settings, state = self.solver(top["solver"][1]) if "solver" in top else (SolverSettings(), DEFAULT_STATE_DIR)
        state_dir = (self.path.parent / state).resolve()
        security = None
        if "security" in top:
            node = top["security"][1]
            try:
                security = parse_security(self.value(node), self.path.parent)
            except ValueError as exc:
                raise self.error(node, str(exc)) from None
        return Project(
            name=name, path=self.path, models=models, connections=connections, settings=settings,
            state_dir=state_dir, file=self.file, security=security,
        )

    # -- models -----------------------------------------------------------------------------------------------------
    def models(self, node: yaml.nodes.Node) -> dict[str, ModelDecl]:
        entries = self.mapping(node, "models", None, noun="model")
        if not entries:
            raise self.error(node, "models: a project needs at least one model")
        models: dict[str, ModelDecl] = {}
        for name, (key, value) in entries.items():
            if not name.isidentifier() or keyword.iskeyword(name):
                raise self.error(key, f"models: {name!r} is not a valid model name "
                                      "(letters, digits and _, not starting with a digit, not a Python keyword)")
            where = f"models.{name}"
            if not isinstance(value, yaml.MappingNode):
                raise self.error(value, f"{where}: expected a mapping with run or address, got {self.describe(value)}")
            # an FMU: hosted as FMU_RUN, the file checked here (adapters/fmu reads it when its host starts)
            is_fmu = any(isinstance(k, yaml.ScalarNode) and k.value == "fmu" for k, _ in value.value)
            fields = self.mapping(value, where, _FMU_KEYS if is_fmu else _MODEL_KEYS)
            philote = None
            if "philote" in fields:  # a Philote discipline: hosted as a run model of the Philote adapter
                if "run" in fields or "address" in fields:
                    raise self.error(key, f"{where}: has philote and {'run' if 'run' in fields else 'address'}; "
                                          "give one")
                philote = self.address(fields["philote"][1], f"{where}.philote")
                fields["run"] = (fields["philote"][0], yaml.ScalarNode("tag:yaml.org,2002:str", PHILOTE_RUN))
            if not is_fmu and ("run" in fields) == ("address" in fields):
                what = "has both run and address; give one" if "run" in fields else \
                    "needs run (package.module:Class) or address (host:port)"
                raise self.error(key, f"{where}: {what}")
            run = address = fmu = None
            if "fmu" in fields:
                fmu = self.fmu(fields["fmu"][1], f"{where}.fmu")
                run = FMU_RUN
            elif "run" in fields:
                run = self.text(fields["run"][1], f"{where}.run")
                if not _RUN.match(run):
                    raise self.error(fields["run"][1], f"{where}.run: {run!r} is not of the form package.module:Class")
            else:
                address = self.address(fields["address"][1], f"{where}.address")
            options: dict[str, Any] = {}
            if "options" in fields:
                options_node = fields["options"][1]
                if address is not None:
                    raise self.error(fields["options"][0], f"{where}.options: options apply only to a model with run")
                for option, (option_key, _) in self.mapping(options_node, f"{where}.options", None).items():
                    if not option.isidentifier() or keyword.iskeyword(option):
                        raise self.error(option_key, f"{where}.options: {option!r} is not a keyword argument name")
                options = dict(self.value(options_node))
                if fmu is not None and "fmu" in options:
                    raise self.error(options_node, f"{where}.options: fmu is the entry's own key, not an option")
            if fmu is not None:
                options = {"fmu": fmu, **options}
            replicas = 1
            if philote is not None:
                options["address"] = philote
            if "replicas" in fields:
                replicas_key, replicas_node = fields["replicas"]
                if address is not None:
                    raise self.error(replicas_key, f"{where}.replicas: replicas apply only to a model with run")
                replicas = self.value(replicas_node) if isinstance(replicas_node, yaml.ScalarNode) else None
                if isinstance(replicas, bool) or not isinstance(replicas, int) or not 1 <= replicas <= MAX_REPLICAS:
                    raise self.error(replicas_node, f"{where}.replicas: expected a whole number from 1 to "
                                                    f"{MAX_REPLICAS}, got {self.describe(replicas_node)}")
            models[name] = ModelDecl(name, run, address, options, _line(key), replicas, fmu=fmu)
        return models

    def fmu(self, node: yaml.nodes.Node, where: str) -> str:
        """An FMU's path (relative to the project file), checked to be a zip holding modelDescription.xml."""
        text = self.text(node, where)
        path = (self.path.parent / text).resolve()
        if not path.is_file():
            raise self.error(node, f"{where}: no FMU at {text} ({path} is {'a folder' if path.is_dir() else 'missing'})")
        try:
            with zipfile.ZipFile(path) as archive:
                names = set(archive.namelist())
        except (zipfile.BadZipFile, OSError) as exc:
            raise self.error(node, f"{where}: {text} is not an FMU: not a zip archive ({exc})") from None
        if "modelDescription.xml" not in names:
            raise self.error(node, f"{where}: {text} is not an FMU: the archive has no modelDescription.xml")
        return str(path)

    def address(self, node: yaml.nodes.Node, where: str) -> str:
        address = self.text(node, where)
        # dns:///host:port: every address the name resolves to (replicas behind one name), spread by round_robin
        host, colon, port = address.removeprefix(DNS_SCHEME).rpartition(":")
        valid_host = bool(re.fullmatch(r"\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9._-]*[A-Za-z0-9])?", host))
        if not colon or not valid_host or not port.isdigit() or not 0 < int(port) < 65536:
            form = "dns:///host:port" if address.startswith(DNS_SCHEME) else "host:port"
            raise self.error(node, f"{where}: {address!r} is not of the form {form} (port 1 to 65535)")
        return address

    # -- connections ------------------------------------------------------------------------------------------------
    def connections(self, node: yaml.nodes.Node, models: Mapping[str, ModelDecl]) -> list[ConnectionDecl]:
        if isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null":
            return []
        if not isinstance(node, yaml.SequenceNode):
            raise self.error(node, f"connections: expected a list, got {self.describe(node)}")
        connections: list[ConnectionDecl] = []
        driven: dict[str, int] = {}
        for item in node.value:
            decl = self.connection(item, models)
            if decl.target in driven:
                raise self.error(item, f"{decl.target} has two sources: this connection and the one at line "
                                       f"{driven[decl.target]}")
            driven[decl.target] = decl.line
            connections.append(decl)
        return connections

    def connection(self, node: yaml.nodes.Node, models: Mapping[str, ModelDecl]) -> ConnectionDecl:
        form = 'write "target <- source" or "target = expression"'
        if not isinstance(node, yaml.ScalarNode) or node.tag == "tag:yaml.org,2002:null":
            raise self.error(node, f"connections: a connection is text, got {self.describe(node)}; {form}")
        text = node.value.strip()
        match = _CONNECTION.match(text)
        if not match:
            raise self.error(node, f"{text!r} is not a connection; {form}")
        target, op, rest = match["target"], match["op"], match["rest"].strip()
        self.check_path(node, target, models, "the target")
        if op == "<-":
            if not is_path(rest):
                raise self.error(node, f"{target} <- {rest}: the source of a plain connection is model.param; "
                                       f'for an expression write "{target} = {rest}"')
            self.check_path(node, rest, models, "the source")
            return ConnectionDecl(target, (rest,), None, _line(node))
        try:
            expression = _expr.parse(rest)
        except ExpressionError as exc:
            raise self.error(node, exc.message) from None
        if not expression.references:
            raise self.error(node, f'"{expression.text}": the expression reads no parameter; '
                                   "give the input a value instead")
        for source in expression.references:
            self.check_path(node, source, models, "the source")
        return ConnectionDecl(target, expression.references, expression.text, _line(node))

    def check_path(self, node: yaml.nodes.Node, path: str, models: Mapping[str, ModelDecl], role: str) -> None:
        try:
            model = parse_path(path).model
        except ValidationError:
            raise self.error(node, f"{role} {path!r} is not of the form model.param") from None
        if model not in models:
            raise self.error(node, f"{path}: unknown model {model}{_hint(model, models)}")

    # -- solver settings --------------------------------------------------------------------------------------------
    def solver(self, node: yaml.nodes.Node) -> tuple[SolverSettings, str]:
        if isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null":
            return SolverSettings(), DEFAULT_STATE_DIR
        fields = self.mapping(node, "solver", _SOLVER_KEYS)
        values: dict[str, Any] = {}
        if "tolerance" in fields:
            values["tolerance"] = self.positive(fields["tolerance"][1], "solver.tolerance")
        if "max_iterations" in fields:
            values["max_iterations"] = self.iterations(fields["max_iterations"][1])
        if "aitken" in fields:
            aitken = self.value(fields["aitken"][1])
            if not isinstance(aitken, bool):
                raise self.error(fields["aitken"][1], f"solver.aitken: must be true or false, got "
                                                      f"{self.describe(fields['aitken'][1])}")
            values["aitken"] = aitken
        if "max_relaxation" in fields:
            values["max_relaxation"] = self.positive(fields["max_relaxation"][1], "solver.max_relaxation")
        if "model_timeout" in fields:
            values["model_timeout"] = self.timeout(fields["model_timeout"][1])
        state = self.text(fields["state"][1], "solver.state") if "state" in fields else DEFAULT_STATE_DIR
        return SolverSettings(**values), state

    def number(self, node: yaml.nodes.Node) -> float | None:
        """A finite number, or None when the node is not one."""
        if not isinstance(node, yaml.ScalarNode):
            return None
        value = self.value(node)
        if isinstance(value, bool):
            return None
        if isinstance(value, str):  # YAML 1.1 reads 1e-10 (no dot) as text
            try:
                value = float(value)
            except ValueError:
                return None
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            return None
        return float(value)

    def positive(self, node: yaml.nodes.Node, where: str) -> float:
        value = self.number(node)
        if value is None or value <= 0:
            raise self.error(node, f"{where}: must be a number above 0, got {self.describe(node)}")
        return value

    def iterations(self, node: yaml.nodes.Node) -> int:
        value = self.value(node) if isinstance(node, yaml.ScalarNode) else None
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise self.error(node, f"solver.max_iterations: must be an integer of at least 1, got "
                                   f"{self.describe(node)}")
        if value > MAX_ITERATIONS:
            raise self.error(node, f"solver.max_iterations: {value} is above the maximum {MAX_ITERATIONS}")
        return value

    def timeout(self, node: yaml.nodes.Node) -> float:
        where = "solver.model_timeout"
        seconds = self.number(node)
        if seconds is None:
            if not isinstance(node, yaml.ScalarNode):
                raise self.error(node, f"{where}: expected a time such as 30 s, got {self.describe(node)}")
            try:
                magnitude, unit = parse_quantity(node.value)
                seconds = conversion(unit, "s").apply(magnitude) if unit else magnitude
            except UnitError as exc:
                why = exc.message if exc.message.startswith(("unit ", "quantity ")) else \
                    self.unit_dimension(node.value)
                raise self.error(node, f"{where}: {node.value!r} is not a time such as 30 s ({why})") from None
        if not seconds > 0 or not math.isfinite(seconds):
            raise self.error(node, f"{where}: must be above 0 s, got {node.value}")
        if seconds > MAX_MODEL_TIMEOUT:
            raise self.error(node, f"{where}: {node.value} is above the maximum {MAX_MODEL_TIMEOUT:g} s")
        return float(seconds)

    @staticmethod
    def unit_dimension(text: str) -> str:
        try:
            _, unit = parse_quantity(text)
        except UnitError:
            return "it does not read as a quantity"
        return f"{format_unit(unit)} is {dimensionality(unit)}, expected [time]"


# -- phase 2: bind ------------------------------------------------------------------------------------------------

_TYPE_WORD = {t: t.name.lower() for t in ValueType}
_NUMERIC = (ValueType.REAL, ValueType.INTEGER, ValueType.ARRAY)


def _unit_words(unit: str) -> str:
    """ "mm ([length])", "dimensionless"."""
    if not unit.strip():
        return "dimensionless"
    return f"{format_unit(unit)} ({dimensionality(unit)})"


def _shape_words(shape: tuple[int, ...]) -> str:
    return "x".join("any" if s == -1 else str(s) for s in shape) or "any shape"


class BoundConnection:
    """A connection checked against the interfaces, with its conversion fixed.

    :meth:`compute` gives the target's value, in the target's unit, from the
    sources' values in theirs.  A plain connection applies ``target = source *
    scale + offset``; an expression converts each source to SI base units by a
    fixed affine map, evaluates on plain floats or arrays, and converts the
    result to the target's unit (``scale`` and ``offset`` are that last map).
    """

    __slots__ = ("_compute", "expression", "expression_text", "line", "offset", "scale", "sources", "target")

    def __init__(self, decl: ConnectionDecl, conversion: Conversion, compute: Callable[[Mapping[str, Any]], Any],
                 expression: _expr.Expression | None = None) -> None:
        self.target: str = decl.target
        self.sources: tuple[str, ...] = decl.sources
        self.expression_text: str | None = decl.expression_text
        self.line: int = decl.line
        self.scale: float = conversion.scale
        self.offset: float = conversion.offset
        #: The parsed expression, or None for a plain connection.
        self.expression = expression
        self._compute = compute

    def __repr__(self) -> str:
        return f"BoundConnection({self.text!r})"

    @property
    def is_plain(self) -> bool:
        return self.expression_text is None

    @property
    def text(self) -> str:
        if self.expression_text is None:
            return f"{self.target} <- {self.sources[0]}"
        return f"{self.target} = {self.expression_text}"

    def compute(self, values: Mapping[str, Any]) -> Any:
        """The target's value from ``values`` ("model.param" -> value); KeyError if a source is missing."""
        return self._compute(values)


@dataclass(frozen=True)
class BoundProject:
    """A project checked against its models' interfaces."""

    project: Project
    interfaces: Mapping[str, Interface]
    connections: tuple[BoundConnection, ...]
    #: Every input that no connection drives, as sorted "model.param" paths.
    free_inputs: tuple[str, ...]
    graph: ModelGraph

    def spec(self, path: str) -> ParameterSpec:
        """The spec of "model.param"; NotFoundError("unknown parameter ...") if there is none."""
        model, param = split_path(path)
        interface = self.interfaces.get(model)
        if interface is None:
            raise NotFoundError(f"unknown parameter {path}: no model {model}{_hint(model, self.interfaces)}")
        if param not in interface:
            names = [p.name for p in interface.parameters]
            raise NotFoundError(f"unknown parameter {path}{_hint(param, names)}")
        return interface[param]

    def has(self, path: str) -> bool:
        """Whether the project has a parameter at ``path``."""
        model, param = split_path(path)
        return model in self.interfaces and param in self.interfaces[model]


def bind(project: Project, interfaces: Mapping[str, Interface]) -> BoundProject:
    """Check ``project`` against the models' interfaces and fix every conversion.

    ``interfaces`` maps each model name of the project to its interface; other
    entries are ignored.  Raises ProjectError(file, line, what) on the first problem.
    """
    file = project.file or str(project.path)
    for name, decl in project.models.items():
        if name not in interfaces:
            raise ProjectError(file, decl.line, f"model {name}: no interface (is the model running?)")
    used = {name: interfaces[name] for name in project.models}
    binder = _Binder(file, used)
    connections = tuple(binder.connection(c) for c in project.connections)
    driven = {c.target for c in connections}
    free = tuple(sorted(f"{name}.{p.name}" for name, interface in used.items() for p in interface.inputs
                        if f"{name}.{p.name}" not in driven))
    graph = ModelGraph(used, connections)
    return BoundProject(project=project, interfaces=used, connections=connections, free_inputs=free, graph=graph)


class _Binder:
    """Phase 2 for one connection at a time."""

    def __init__(self, file: str, interfaces: Mapping[str, Interface]) -> None:
        self.file = file
        self.interfaces = interfaces

    def error(self, decl: ConnectionDecl, what: str) -> ProjectError:
        return ProjectError(self.file, decl.line, what)

    def lookup(self, decl: ConnectionDecl, path: str) -> ParameterSpec:
        model, param = split_path(path)
        interface = self.interfaces[model]
        if param not in interface:
            names = [p.name for p in interface.parameters]
            raise self.error(decl, f"{path}: {model} has no parameter {param}{_hint(param, names)}")
        return interface[param]

    def connection(self, decl: ConnectionDecl) -> BoundConnection:
        target = self.lookup(decl, decl.target)
        if not target.is_input:
            raise self.error(decl, f"{decl.target} is an output of {split_path(decl.target).model}; "
                                   "a connection drives an input")
        sources = [self.lookup(decl, s) for s in decl.sources]
        for path, spec in zip(decl.sources, sources):
            if spec.is_input:
                raise self.error(decl, f"{path} is an input of {split_path(path).model}; "
                                       "a connection reads an output")
        if decl.expression_text is None:
            return self.plain(decl, sources[0], target)
        return self.expression(decl, sources, target)

    # -- plain connections ------------------------------------------------------------------------------------------
    def plain(self, decl: ConnectionDecl, source: ParameterSpec, target: ParameterSpec) -> BoundConnection:
        src, dst = decl.sources[0], decl.target
        s, t = source.type, target.type
        fits = s is t or (s is ValueType.INTEGER and t is ValueType.REAL) or \
            (s is ValueType.CHOICE and t is ValueType.TEXT)
        if not fits:
            raise self.error(decl, f"cannot connect {src} ({_TYPE_WORD[s]}) to {dst} ({_TYPE_WORD[t]})")
        if s is ValueType.CHOICE and t is ValueType.CHOICE:
            missing = [c for c in source.choices if c not in target.choices]
            if missing:
                raise self.error(decl, f"cannot connect {src} to {dst}: {', '.join(missing)} "
                                       f"{'is not a choice' if len(missing) == 1 else 'are not choices'} of {dst}")
        if s is ValueType.ARRAY and source.shape and target.shape and (
                len(source.shape) != len(target.shape)
                or any(a != b and -1 not in (a, b) for a, b in zip(source.shape, target.shape))):
            raise self.error(decl, f"cannot connect {src} (shape {_shape_words(source.shape)}) to {dst} "
                                   f"(shape {_shape_words(target.shape)})")
        if s is ValueType.BLOB and source.media_type and target.media_type and source.media_type != target.media_type:
            raise self.error(decl, f"cannot connect {src} ({source.media_type}) to {dst} ({target.media_type})")
        if s not in _NUMERIC:
            return BoundConnection(decl, Conversion(), lambda values: values[src])
        try:
            conv = conversion(source.unit, target.unit)
        except UnitError:
            raise self.error(decl, f"cannot connect {src} in {_unit_words(source.unit)} to {dst} in "
                                   f"{_unit_words(target.unit)}") from None
        if t is ValueType.INTEGER and not conv.is_identity:
            raise self.error(decl, f"cannot connect {src} in {format_unit(source.unit)} to {dst} in "
                                   f"{format_unit(target.unit)}: an integer takes no unit conversion")
        scale, offset = conv.scale, conv.offset
        compute: Callable[[Mapping[str, Any]], Any]
        if t is ValueType.INTEGER:
            compute = lambda values: int(values[src])  # noqa: E731
        elif t is ValueType.REAL:
            compute = (lambda values: float(values[src])) if conv.is_identity else \
                (lambda values: float(values[src]) * scale + offset)
        else:
            compute = (lambda values: values[src]) if conv.is_identity else \
                (lambda values: np.asarray(values[src], dtype=float) * scale + offset)
        return BoundConnection(decl, conv, compute)

    # -- expression connections -------------------------------------------------------------------------------------
    def expression(self, decl: ConnectionDecl, sources: list[ParameterSpec], target: ParameterSpec) -> BoundConnection:
        assert decl.expression_text is not None
        expression = _expr.parse(decl.expression_text)
        quoted = f'"{expression.text}"'
        trials: dict[str, Any] = {}
        inputs: list[tuple[str, Conversion]] = []
        exact = True
        for path, spec in zip(decl.sources, sources):
            if spec.type not in _NUMERIC:
                raise self.error(decl, f"{quoted}: {path} is {_TYPE_WORD[spec.type]}; an expression reads numbers")
            base = registry.Quantity(1.0, parse_unit(spec.unit)).to_base_units().units
            inputs.append((path, conversion(spec.unit, str(base))))
            if spec.type is ValueType.ARRAY:
                exact = exact and bool(spec.shape) and -1 not in spec.shape
                shape = tuple(1 if n == -1 else n for n in spec.shape) or (1,)
                trials[path] = registry.Quantity(np.ones(shape), base)
            else:
                trials[path] = registry.Quantity(1.0, base)
        try:
            result = expression.evaluate_quantities(trials)
        except ExpressionError as exc:
            raise self.error(decl, exc.message) from None
        magnitude = result.magnitude if isinstance(result, registry.Quantity) else result
        shape = np.shape(magnitude)
        gives = "truth value" if expression.is_truth else "number"
        if shape:
            gives = f"array of {gives}s"
        dst = decl.target
        wants = {ValueType.REAL: "number", ValueType.INTEGER: "number", ValueType.ARRAY: "array of numbers",
                 ValueType.BOOLEAN: "truth value"}.get(target.type)
        if wants != gives:
            hint = " (reduce it with sum, mean, min, max or norm)" if gives == "array of numbers" and \
                wants == "number" else ""
            raise self.error(decl, f"{quoted}: gives {'an' if gives[0] == 'a' else 'a'} {gives}, but {dst} is "
                                   f"{_TYPE_WORD[target.type]}{hint}")
        if exact and target.shape and -1 not in target.shape and tuple(target.shape) != shape:
            raise self.error(decl, f"{quoted}: gives shape {_shape_words(shape)}, but {dst} has shape "
                                   f"{_shape_words(target.shape)}")
        if expression.is_truth:
            out = Conversion()
        else:
            units = result.units if isinstance(result, registry.Quantity) else registry.dimensionless
            try:
                out = conversion(str(units), target.unit)
            except UnitError:
                raise self.error(decl, f"{quoted}: gives {_result_words(units)}, but {dst} is in "
                                       f"{_unit_words(target.unit)}") from None
            if target.type is ValueType.INTEGER and out.offset != 0.0:
                raise self.error(decl, f"{quoted}: an integer takes no offset conversion "
                                       f"({format_unit(str(units))} to {format_unit(target.unit)})")
        return BoundConnection(decl, out, _expression_compute(expression, inputs, out, target.type), expression)


def _result_words(units: pint.Unit) -> str:
    if not units.dimensionality:
        return "a dimensionless value"
    return f"{units:~} ({units.dimensionality})"


def _expression_compute(expression: _expr.Expression, inputs: list[tuple[str, Conversion]], out: Conversion,
                        kind: ValueType) -> Callable[[Mapping[str, Any]], Any]:
    """The hot path of an expression connection: fixed affine maps around a numpy evaluation."""
    identity = [path for path, conv in inputs if conv.is_identity]
    scaled = [(path, conv.scale, conv.offset) for path, conv in inputs if not conv.is_identity]
    evaluate = expression.evaluate
    scale, offset, plain = out.scale, out.offset, out.is_identity

    def base_values(values: Mapping[str, Any]) -> dict[str, Any]:
        base = {path: values[path] for path in identity}
        for path, s, o in scaled:
            base[path] = values[path] * s + o
        return base

    if kind is ValueType.BOOLEAN:
        return lambda values: bool(evaluate(base_values(values)))
    if kind is ValueType.ARRAY:
        if plain:
            return lambda values: np.asarray(evaluate(base_values(values)), dtype=float)
        return lambda values: np.asarray(evaluate(base_values(values)), dtype=float) * scale + offset
    if kind is ValueType.INTEGER:
        def integer(values: Mapping[str, Any]) -> Any:
            x = float(evaluate(base_values(values))) * scale + offset
            return int(x) if x.is_integer() else x
        return integer
    if plain:
        return lambda values: float(evaluate(base_values(values)))
    return lambda values: float(evaluate(base_values(values))) * scale + offset
