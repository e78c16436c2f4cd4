"""A Loom model, or a whole running project, served as a Philote explicit discipline.

:class:`ModelBackend` wraps one :class:`loom.Model` (``loom philote serve MODEL``);
:class:`ProjectBackend` the running project's solver (``loom philote serve
--project``): chosen free inputs in, chosen outputs out, each evaluation a dry run
(or a commit).  :class:`DisciplineServicer` speaks Philote's ``DisciplineService``
and ``ExplicitService`` over either; :func:`build_server` puts it on a gRPC server.

How Loom's parameters become Philote variables (docs/interop.md has the tables):

- real -> a continuous variable of shape (1,); array -> continuous, its declared
  shape; integer, boolean, text, choice -> a discrete variable (a
  ``google.protobuf.Value``); a blob has no Philote form and is an error at start.
- units through :mod:`.units` (an unmappable unit is an error at start naming
  the variable); Philote's metadata has no bounds, so the server enforces them:
  an input out of bounds fails the call (INVALID_ARGUMENT) naming the variable.
- partials: every (continuous output, continuous input) pair the output depends
  on.  A model with a ``compute_partials(inputs)`` method returning
  ``{(output, input): array}`` gives its own; otherwise finite differences
  (central, one-sided at a bound), and then the discipline offers the options
  ``partials_fd_step`` and ``partials_fd_form``: their presence in
  GetAvailableOptions is the statement that the partials are finite differences.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent import futures
from dataclasses import dataclass
from typing import Any

import grpc
import numpy as np
from google.protobuf import empty_pb2
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

from loom import Model
from loom._exceptions import LoomError, ValidationError
from loom.evaluation import check_inputs, evaluate
from loom.types import ParameterSpec, ValueType

from ._wire import DEFAULT_CHUNK, MAX_CHUNK, Assembler, WireError, chunks, data_pb2, disciplines_pb2, \
    disciplines_pb2_grpc, from_value, to_value
from .units import UnitMappingError, to_openmdao

log = logging.getLogger("loom.philote.server")

_DISCRETE = (ValueType.INTEGER, ValueType.BOOLEAN, ValueType.TEXT, ValueType.CHOICE)
#: The default relative step of the finite differences.
DEFAULT_FD_STEP = 1e-6
FD_FORMS = ("central", "forward")


@dataclass(frozen=True, eq=False)  # hashed by identity: a spec may hold an array default
class Variable:
    """One Loom parameter as a Philote variable."""

    name: str  # on the wire
    key: str  # the backend's own name: a model's parameter or a project's "model.param"
    spec: ParameterSpec
    units: str | None  # OpenMDAO's
    shape: tuple[int, ...]
    discrete: bool

    @property
    def size(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1


def variables(entries: Iterable[tuple[str, str, ParameterSpec]], who: str) -> list[Variable]:
    """Each (wire name, key, spec) as a Variable; LoomError naming every variable that has no Philote form."""
    out: list[Variable] = []
    problems: list[str] = []
    for name, key, spec in entries:
        where = f"{who}.{key}" if "." not in key else key
        if spec.type is ValueType.BLOB:
            problems.append(f"{where}: a blob has no Philote equivalent")
            continue
        if spec.type is ValueType.ARRAY and (not spec.shape or -1 in spec.shape):
            problems.append(f"{where}: an array of open shape ({spec.shape or 'any'}) cannot be served; "
                            "declare its shape")
            continue
        discrete = spec.type in _DISCRETE
        units = None
        if not discrete:
            try:
                units = to_openmdao(spec.unit)
            except UnitMappingError as exc:
                problems.append(f"{where}: {exc.message}")
                continue
        shape = tuple(spec.shape) if spec.type is ValueType.ARRAY else ((1,) if not discrete else ())
        out.append(Variable(name, key, spec, units, shape, discrete))
    if problems:
        raise LoomError(f"cannot serve {who} as a Philote discipline: {'; '.join(problems)}")
    return out


class Backend:
    """What a discipline evaluates: inputs and outputs as Variables, an evaluation, optional own partials."""

    name: str = ""
    version: str = ""
    inputs: list[Variable]
    outputs: list[Variable]

    def evaluate(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Outputs (by key) from inputs (by key; absent ones take their defaults)."""
        raise NotImplementedError

    def depends(self, output: Variable, input_: Variable) -> bool:
        return True

    def own_partials(self) -> Callable[[Mapping[str, Any]], Mapping[tuple[str, str], Any]] | None:
        return None

    def defaults(self) -> dict[str, Any]:
        return {v.key: v.spec.default for v in self.inputs}


class ModelBackend(Backend):
    """One Loom model in this process."""

    def __init__(self, model: Model, *, name: str = "") -> None:
        self.model = model
        self.interface = model.interface
        self.name = name or self.interface.name
        self.version = self.interface.version
        self.inputs = variables(((p.name, p.name, p) for p in self.interface.inputs), self.name)
        self.outputs = variables(((p.name, p.name, p) for p in self.interface.outputs), self.name)

    def evaluate(self, values: Mapping[str, Any]) -> dict[str, Any]:
        return evaluate(self.model, values, who=self.name)

    def depends(self, output: Variable, input_: Variable) -> bool:
        return input_.key in self.interface.depends_on(output.key)

    def own_partials(self):  # noqa: ANN201
        method = getattr(self.model, "compute_partials", None)
        if not callable(method):
            return None

        def partials(values: Mapping[str, Any]) -> Mapping[tuple[str, str], Any]:
            checked = check_inputs(self.interface, values, who=self.name)
            try:
                return method(checked)
            except LoomError:
                raise
            except Exception as exc:
                raise LoomError(f"{self.name}: compute_partials() raised {type(exc).__name__}: {exc}") from exc
        return partials


def parse_selection(text: str, what: str) -> list[tuple[str, str]]:
    """``"x=design.x,design.z1"`` as [(wire name, path)]: a bare path is named with its dot as ``__``."""
    out: list[tuple[str, str]] = []
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        name, sep, path = item.partition("=")
        name, path = (name.strip(), path.strip()) if sep else (item.replace(".", "__"), item)
        if not name.isidentifier():
            raise LoomError(f"{what}: {name!r} is not a valid Philote variable name (letters, digits and _)")
        out.append((name, path))
    names = [n for n, _ in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise LoomError(f"{what}: {', '.join(twice)} named twice")
    if not out:
        raise LoomError(f"{what}: name at least one parameter (model.param, or NAME=model.param)")
    return out


class ProjectBackend(Backend):
    """The running project's solver: each evaluation a dry run of the chosen free inputs (or a commit)."""

    def __init__(self, client: Any, inputs: Sequence[tuple[str, str]], outputs: Sequence[tuple[str, str]], *,
                 commit: bool = False, author: str = "philote") -> None:
        self.client = client
        self.commit = commit
        self.author = author
        info = client.describe()
        self.name = info.name
        self.version = str(info.head_revision)
        problems: list[str] = []
        free = set(info.free_inputs)
        for _, path in inputs:
            spec = info.find(path)
            if spec is None:
                problems.append(f"{path}: no such parameter in project {info.name}")
            elif not spec.is_input:
                problems.append(f"{path}: an output; --inputs takes free inputs")
            elif path not in free:
                problems.append(f"{path}: driven by a connection; --inputs takes free inputs")
        for _, path in outputs:
            spec = info.find(path)
            if spec is None:
                problems.append(f"{path}: no such parameter in project {info.name}")
            elif spec.is_input:
                problems.append(f"{path}: an input; --outputs takes outputs")
        if problems:
            raise LoomError(f"cannot serve project {info.name} as a Philote discipline: {'; '.join(problems)}")
        self.inputs = variables(((n, p, info.spec(p)) for n, p in inputs), info.name)
        self.outputs = variables(((n, p, info.spec(p)) for n, p in outputs), info.name)
        self._paths = [v.key for v in self.outputs]

    def evaluate(self, values: Mapping[str, Any]) -> dict[str, Any]:
        result = self.client.propagate(dict(values), dry_run=not self.commit, author=self.author,
                                       message="Philote ComputeFunction", outputs=[] if self.commit else self._paths)
        out = {c.path: c.new for c in result.changes if c.path in self._paths}
        missing = [p for p in self._paths if p not in out]
        if missing:  # unchanged by the propagation: the values of its (base) revision
            out.update(self.client.get(missing, revision=result.revision))
        return out

    def defaults(self) -> dict[str, Any]:
        """An input not sent keeps the project's value at the head."""
        return self.client.get([v.key for v in self.inputs])


class DisciplineServicer(disciplines_pb2_grpc.DisciplineServiceServicer, disciplines_pb2_grpc.ExplicitServiceServicer):
    """Philote's discipline and explicit services over one Backend."""

    def __init__(self, backend: Backend, *, fd_step: float = DEFAULT_FD_STEP, fd_form: str = "central") -> None:
        self.backend = backend
        self._lock = threading.Lock()
        self.chunk = DEFAULT_CHUNK
        self._own = backend.own_partials()
        self.fd_step, self.fd_form = self._check_fd(fd_step, fd_form)
        self._inputs = {v.name: v for v in backend.inputs}
        self._outputs = {v.name: v for v in backend.outputs}
        self._pairs = [(o, i) for o in backend.outputs if not o.discrete for i in backend.inputs
                       if not i.discrete and backend.depends(o, i)]

    @staticmethod
    def _check_fd(step: float, form: str) -> tuple[float, str]:
        if not (isinstance(step, (int, float)) and not isinstance(step, bool) and 0 < step < 1):
            raise WireError(f"partials_fd_step: {step!r} is not a number between 0 and 1")
        if form not in FD_FORMS:
            raise WireError(f"partials_fd_form: {form!r} is not one of {', '.join(FD_FORMS)}")
        return float(step), form

    @property
    def partials_method(self) -> str:
        return "the model's own" if self._own else f"finite differences ({self.fd_form}, relative step {self.fd_step:g})"

    # -- the discipline service ----------------------------------------------------------------------------------
    def GetInfo(self, request, context):  # noqa: N802, ANN001
        return data_pb2.DisciplineProperties(continuous=True, differentiable=True, provides_gradients=True,
                                             name=self.backend.name, version=self.backend.version)

    def SetStreamOptions(self, request, context):  # noqa: N802, ANN001
        if not 1 <= request.num_double <= MAX_CHUNK:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"num_double: {request.num_double} is not from 1 to {MAX_CHUNK}")
        with self._lock:
            self.chunk = int(request.num_double)
        return empty_pb2.Empty()

    def GetAvailableOptions(self, request, context):  # noqa: N802, ANN001
        if self._own:
            return data_pb2.OptionsList()
        return data_pb2.OptionsList(options=["partials_fd_step", "partials_fd_form"],
                                    type=[data_pb2.kDouble, data_pb2.kString])

    def SetOptions(self, request, context):  # noqa: N802, ANN001
        given = dict(request.options.items()) if request.HasField("options") else {}
        known = () if self._own else ("partials_fd_step", "partials_fd_form")
        unknown = sorted(set(given) - set(known))
        if unknown:
            offered = ", ".join(known) or "none: the partials are the model's own"
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} (options: {offered})")
        try:
            step, form = self._check_fd(given.get("partials_fd_step", self.fd_step),
                                        given.get("partials_fd_form", self.fd_form))
        except WireError as exc:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, exc.message)
        with self._lock:
            self.fd_step, self.fd_form = step, form
        return empty_pb2.Empty()

    def Setup(self, request, context):  # noqa: N802, ANN001
        return empty_pb2.Empty()  # the variables are fixed when the server starts

    def GetVariableDefinitions(self, request, context):  # noqa: N802, ANN001
        for kind, discrete_kind, group in ((data_pb2.kInput, data_pb2.kDiscreteInput, self.backend.inputs),
                                           (data_pb2.kOutput, data_pb2.kDiscreteOutput, self.backend.outputs)):
            for v in group:
                yield data_pb2.VariableMetaData(type=discrete_kind if v.discrete else kind, name=v.name,
                                                shape=list(v.shape), units=v.units or "")

    def GetPartialDefinitions(self, request, context):  # noqa: N802, ANN001
        for o, i in self._pairs:
            yield data_pb2.PartialsMetaData(name=o.name, subname=i.name, shape=[o.size, i.size])

    def SetVariableShapes(self, request_iterator, context):  # noqa: N802, ANN001
        for meta in request_iterator:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"variable {meta.name!r} does not allow dynamic shapes (every shape is declared)")
        return empty_pb2.Empty()

    # -- the explicit service ------------------------------------------------------------------------------------
    def ComputeFunction(self, request_iterator, context):  # noqa: N802, ANN001
        values = self._call(context, lambda: self._read_inputs(request_iterator))
        outputs = self._call(context, lambda: self.backend.evaluate(values))
        yield from self._call(context, lambda: list(self._output_messages(outputs)))

    def _output_messages(self, outputs: Mapping[str, Any]) -> Iterable[Any]:
        chunk = self.chunk
        for v in self.backend.outputs:
            if v.key not in outputs:
                raise LoomError(f"{self.backend.name}: {v.key} is missing from the evaluation")
            value = outputs[v.key]
            if v.discrete:
                yield data_pb2.VariableMessage(discrete=data_pb2.DiscreteVariable(
                    name=v.name, type=data_pb2.kDiscreteOutput, value=to_value(value)))
            else:
                yield from chunks(v.name, data_pb2.kOutput, np.asarray(value, dtype=float), chunk)

    def ComputeGradient(self, request_iterator, context):  # noqa: N802, ANN001
        values = self._call(context, lambda: self._read_inputs(request_iterator))
        jacobian = self._call(context, lambda: self._partials(values))
        chunk = self.chunk
        for (o, i), block in jacobian.items():
            yield from chunks(o.name, data_pb2.kPartial, block, chunk, subname=i.name)

    # -- the work ------------------------------------------------------------------------------------------------
    @staticmethod
    def _call(context, work: Callable[[], Any]) -> Any:  # noqa: ANN001
        try:
            return work()
        except (ValidationError, WireError) as exc:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, exc.message)
        except LoomError as exc:
            context.abort(grpc.StatusCode.INTERNAL, exc.message)
        except Exception as exc:  # a bug here or in a model's compute_partials: said, and kept in the log
            log.exception("unexpected error")
            context.abort(grpc.StatusCode.INTERNAL, f"unexpected {type(exc).__name__}: {exc}")

    def _read_inputs(self, messages: Iterable[Any]) -> dict[str, Any]:
        continuous = Assembler({v.name: v.size for v in self._inputs.values() if not v.discrete}, "input")
        values = self.backend.defaults()
        for message in messages:
            which = message.WhichOneof("payload")
            if which == "continuous":
                a = message.continuous
                if a.type != data_pb2.kInput:
                    raise WireError(f"{a.name}: an explicit discipline takes inputs, not {_kind(a.type)}")
                continuous.add(a.name, a.start, a.end, a.data)
            elif which == "discrete":
                d = message.discrete
                v = self._inputs.get(d.name)
                if d.type != data_pb2.kDiscreteInput or v is None or not v.discrete:
                    raise WireError(f"{d.name}: not a discrete input of this discipline")
                value = from_value(d.value)
                if value is None:  # OpenMDAO's unset discrete input: the parameter's default
                    continue
                if v.spec.type is ValueType.INTEGER and isinstance(value, float) and value.is_integer():
                    value = int(value)
                values[v.key] = value
        incomplete = continuous.incomplete()
        if incomplete:
            raise WireError(f"input {', '.join(incomplete)}: not every value was sent")
        for name in continuous.sent():
            v = self._inputs[name]
            flat = continuous.arrays[name]
            values[v.key] = float(flat[0]) if v.spec.type is ValueType.REAL else flat.reshape(v.shape)
        return values

    def _partials(self, values: Mapping[str, Any]) -> dict[tuple[Variable, Variable], np.ndarray]:
        if self._own:
            given = self._own(values)
            out: dict[tuple[Variable, Variable], np.ndarray] = {}
            for o, i in self._pairs:
                if (o.key, i.key) not in given:
                    raise LoomError(f"{self.backend.name}: compute_partials() gave no d{o.key}/d{i.key}")
                block = np.asarray(given[(o.key, i.key)], dtype=float)
                if block.size != o.size * i.size:
                    raise LoomError(f"{self.backend.name}: d{o.key}/d{i.key} has {block.size} values, expected "
                                    f"{o.size} x {i.size}")
                out[(o, i)] = block.reshape(o.size, i.size)
            return out
        return self._finite_differences(values)

    def _finite_differences(self, values: Mapping[str, Any]) -> dict[tuple[Variable, Variable], np.ndarray]:
        with self._lock:
            step, form = self.fd_step, self.fd_form
        base = dict(values)
        wanted = {o for o, _ in self._pairs}
        at_base: list[Mapping[str, Any]] = []  # the outputs at the point itself, computed if a step is one-sided

        def f0() -> Mapping[str, Any]:
            if not at_base:
                at_base.append(self.backend.evaluate(base))
            return at_base[0]

        out = {(o, i): np.zeros((o.size, i.size)) for o, i in self._pairs}
        for i in {i for _, i in self._pairs}:
            x0 = np.array(base[i.key], dtype=float).ravel()
            for j in range(i.size):
                h = step * max(1.0, abs(x0[j]))
                lo, hi = i.spec.minimum, i.spec.maximum
                up_ok = hi is None or x0[j] + h <= hi
                down_ok = lo is None or x0[j] - h >= lo
                if form == "central" and up_ok and down_ok:
                    points = [(x0[j] + h, 1.0), (x0[j] - h, -1.0)]
                    denominator = 2 * h
                elif up_ok:
                    points, denominator = [(x0[j] + h, 1.0)], h
                elif down_ok:
                    points, denominator = [(x0[j] - h, -1.0)], h
                else:
                    raise LoomError(f"{i.key}: its bounds leave no room for a finite-difference step of {h:g}")
                results = []
                for x, sign in points:
                    xs = x0.copy()
                    xs[j] = x
                    results.append((self.backend.evaluate({**base, i.key: _shaped(i, xs)}), sign))
                if len(results) == 1:
                    results.append((f0(), -results[0][1]))
                (fa, sa), (fb, _) = results
                for o in wanted:
                    if (o, i) in out:
                        d = (np.asarray(fa[o.key], dtype=float).ravel() - np.asarray(fb[o.key], dtype=float).ravel())
                        out[(o, i)][:, j] = sa * d / denominator
        return out


def _shaped(v: Variable, flat: np.ndarray) -> Any:
    return float(flat[0]) if v.spec.type is ValueType.REAL else flat.reshape(v.shape)


def _kind(kind: int) -> str:
    return {data_pb2.kOutput: "outputs", data_pb2.kResidual: "residuals", data_pb2.kPartial: "partials"}.get(
        kind, f"variables of type {kind}")


@dataclass
class Served:
    server: grpc.Server
    port: int
    servicer: DisciplineServicer


def build_server(backend: Backend, *, address: str = "127.0.0.1:0", workers: int = 4,
                 fd_step: float = DEFAULT_FD_STEP, fd_form: str = "central") -> Served:
    """A gRPC server of ``backend`` as a Philote explicit discipline (plus gRPC health), not started."""
    servicer = DisciplineServicer(backend, fd_step=fd_step, fd_form=fd_form)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=workers))
    disciplines_pb2_grpc.add_DisciplineServiceServicer_to_server(servicer, server)
    disciplines_pb2_grpc.add_ExplicitServiceServicer_to_server(servicer, server)
    healthy = health.HealthServicer()
    healthy.set("", health_pb2.HealthCheckResponse.SERVING)
    for service in ("DisciplineService", "ExplicitService"):
        healthy.set(disciplines_pb2.DESCRIPTOR.services_by_name[service].full_name,
                    health_pb2.HealthCheckResponse.SERVING)
    health_pb2_grpc.add_HealthServicer_to_server(healthy, server)
    port = server.add_insecure_port(address)
    if port == 0:
        raise LoomError(f"cannot listen on {address}")
    return Served(server, port, servicer)
