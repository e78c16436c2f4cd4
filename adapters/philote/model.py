"""A Philote explicit discipline as a Loom model: the project file's ``philote: host:port``.

``loom up`` hosts it like any ``run:`` model (``loom.services.model_host`` with
``--model loom.adapters.philote:PhiloteDiscipline``).  At start it asks the
discipline for its variables (SetStreamOptions, SetOptions, Setup,
GetVariableDefinitions) and declares them, units mapped from OpenMDAO's to pint's
(:mod:`.units`; a unit without an equivalent fails the start naming the variable,
so the project never binds).  Each evaluation is one ComputeFunction stream; a
failed call raises :class:`loom.AnalysisError` (or ModelUnavailable, ModelTimeout)
so the propagation fails naming the model.

Continuous variables of shape (1,) are reals, others arrays of their shape.
Philote's metadata does not say what a discrete variable holds, so each discrete
variable is declared by the entry's ``discrete:`` option (``{name: integer |
boolean | text}``); one that is not is an error at start naming it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import grpc
import numpy as np
from google.protobuf import empty_pb2

from loom import Model
from loom._exceptions import AnalysisError, DeclarationError, ModelTimeout, ModelUnavailable
from loom.types import ValueType

from ._wire import DEFAULT_CHUNK, Assembler, WireError, chunks, data_pb2, disciplines_pb2_grpc, from_value, to_value
from .units import UnitMappingError, from_openmdao

#: Seconds a call to the discipline may take (the option ``timeout``).
DEFAULT_TIMEOUT = 30.0
_DISCRETE_TYPES = {"integer": ValueType.INTEGER, "boolean": ValueType.BOOLEAN, "text": ValueType.TEXT}
#: The most variables a discipline may declare (each costs a parameter in every revision).
MAX_VARIABLES = 10_000


class PhiloteDiscipline(Model):
    """A remote Philote explicit discipline, its variables discovered when the model starts."""

    version = "1"

    def __init__(self, *, address: str, timeout: float = DEFAULT_TIMEOUT, chunk: int = DEFAULT_CHUNK,
                 discipline_options: Mapping[str, Any] | None = None,
                 discrete: Mapping[str, str] | None = None, **unknown: Any) -> None:
        if unknown:
            raise DeclarationError(f"philote {address}: unknown option{'s' if len(unknown) > 1 else ''} "
                                   f"{', '.join(sorted(unknown))} (options: timeout, chunk, discipline_options, "
                                   "discrete)")
        if not (isinstance(timeout, (int, float)) and timeout > 0):
            raise DeclarationError(f"philote {address}: timeout {timeout!r} is not a positive number of seconds")
        if not (isinstance(chunk, int) and 1 <= chunk <= 1 << 20):
            raise DeclarationError(f"philote {address}: chunk {chunk!r} is not a whole number from 1 to 1048576")
        self.address = address
        self.timeout = float(timeout)
        self.chunk = chunk
        self.name = f"philote {address}"
        self.description = f"The Philote discipline at {address}."
        self._discrete = dict(discrete or {})
        self._channel = grpc.insecure_channel(address)
        self._disc = disciplines_pb2_grpc.DisciplineServiceStub(self._channel)
        self._explicit = disciplines_pb2_grpc.ExplicitServiceStub(self._channel)
        self._options = dict(discipline_options or {})
        super().__init__(address=address)

    # -- discovery -----------------------------------------------------------------------------------------------
    def _rpc(self, what: str, call, *args):  # noqa: ANN001, ANN202
        try:
            return call(*args, timeout=self.timeout)
        except grpc.RpcError as exc:
            raise DeclarationError(f"philote {self.address}: {what} failed: {_status(exc)}") from None

    def setup(self) -> None:
        self._rpc("SetStreamOptions", self._disc.SetStreamOptions, data_pb2.StreamOptions(num_double=self.chunk))
        options = data_pb2.DisciplineOptions()
        options.options.update(self._options)
        self._rpc("SetOptions", self._disc.SetOptions, options)
        self._rpc("Setup", self._disc.Setup, empty_pb2.Empty())
        metas = self._rpc("GetVariableDefinitions", lambda r, timeout: list(
            self._disc.GetVariableDefinitions(r, timeout=timeout)), empty_pb2.Empty())
        if len(metas) > MAX_VARIABLES:
            raise DeclarationError(f"philote {self.address}: {len(metas)} variables, more than {MAX_VARIABLES}")
        self._continuous_in: dict[str, tuple[int, ...]] = {}
        self._continuous_out: dict[str, tuple[int, ...]] = {}
        self._discrete_in: list[str] = []
        problems: list[str] = []
        kinds = {data_pb2.kInput: "input", data_pb2.kOutput: "output",
                 data_pb2.kDiscreteInput: "input", data_pb2.kDiscreteOutput: "output"}
        seen: set[str] = set()
        for meta in metas:
            if meta.type not in kinds:
                continue  # residuals: an implicit discipline's, not taken
            where = f"philote {self.address}: {kinds[meta.type]} {meta.name}"
            if not meta.name.isidentifier() or meta.name in seen:
                problems.append(f"{where}: not a valid parameter name, or declared twice")
                continue
            seen.add(meta.name)
            if meta.type in (data_pb2.kDiscreteInput, data_pb2.kDiscreteOutput):
                kind = self._discrete.get(meta.name)
                if kind not in _DISCRETE_TYPES:
                    problems.append(f"{where}: a discrete variable; say what it holds with the option "
                                    f"discrete: {{{meta.name}: integer | boolean | text}}")
                    continue
                if meta.type == data_pb2.kDiscreteInput:
                    self.add_input(meta.name, type=_DISCRETE_TYPES[kind])
                    self._discrete_in.append(meta.name)
                else:
                    self.add_output(meta.name, type=_DISCRETE_TYPES[kind])
                continue
            if meta.dynamic_shape:
                problems.append(f"{where}: a dynamic shape cannot be a Loom parameter")
                continue
            try:
                unit = from_openmdao(meta.units)
            except UnitMappingError as exc:
                problems.append(f"{where}: {exc.message}")
                continue
            shape = tuple(int(n) for n in meta.shape) or (1,)
            if any(n < 1 for n in shape) or int(np.prod(shape)) > 1 << 24:
                problems.append(f"{where}: shape {shape} is not a shape Loom takes")
                continue
            scalar = shape == (1,)
            kw: dict[str, Any] = {"type": ValueType.REAL if scalar else ValueType.ARRAY, "unit": unit}
            if not scalar:
                kw["shape"] = shape
            if meta.type == data_pb2.kInput:
                self.add_input(meta.name, **kw, **({} if scalar else {"default": np.zeros(shape)}))
                self._continuous_in[meta.name] = shape
            else:
                self.add_output(meta.name, **kw)
                self._continuous_out[meta.name] = shape
        unused = sorted(set(self._discrete) - seen)
        if unused:
            problems.append(f"philote {self.address}: the option discrete names {', '.join(unused)}, which the "
                            "discipline does not declare")
        if problems:
            raise DeclarationError("; ".join(problems))

    # -- evaluation ----------------------------------------------------------------------------------------------
    def evaluate(self, inputs: Mapping[str, Any]) -> dict[str, Any]:
        messages = []
        for name in self._continuous_in:
            messages.extend(chunks(name, data_pb2.kInput, np.asarray(inputs[name], dtype=float), self.chunk))
        for name in self._discrete_in:
            messages.append(data_pb2.VariableMessage(discrete=data_pb2.DiscreteVariable(
                name=name, type=data_pb2.kDiscreteInput, value=to_value(inputs[name]))))
        sizes = {name: int(np.prod(shape)) for name, shape in self._continuous_out.items()}
        received = Assembler(sizes, "output")
        outputs: dict[str, Any] = {}
        try:
            for message in self._explicit.ComputeFunction(iter(messages), timeout=self.timeout):
                which = message.WhichOneof("payload")
                if which == "continuous" and message.continuous.type == data_pb2.kOutput:
                    a = message.continuous
                    received.add(a.name, a.start, a.end, a.data)
                elif which == "discrete" and message.discrete.type == data_pb2.kDiscreteOutput:
                    d = message.discrete
                    value = from_value(d.value)
                    spec = self.interface[d.name] if d.name in self.interface else None
                    if spec is not None and spec.type is ValueType.INTEGER and isinstance(value, float) \
                            and value.is_integer():
                        value = int(value)
                    outputs[d.name] = value
        except grpc.RpcError as exc:
            code = exc.code()  # type: ignore[attr-defined]
            what = f"Philote ComputeFunction at {self.address} failed: {_status(exc)}"
            if code == grpc.StatusCode.UNAVAILABLE:
                raise ModelUnavailable(self.name, what) from None
            if code == grpc.StatusCode.DEADLINE_EXCEEDED:
                raise ModelTimeout(self.name, what) from None
            raise AnalysisError(self.name, what) from None
        except WireError as exc:
            raise AnalysisError(self.name, f"Philote ComputeFunction at {self.address}: {exc.message}") from None
        # an output not sent whole is left out, for the reply check to name as missing (never sent as zeros)
        for name, shape in self._continuous_out.items():
            if name in received.sent() and name not in received.incomplete():
                flat = received.arrays[name]
                outputs[name] = float(flat[0]) if shape == (1,) else flat.reshape(shape)
        return outputs

    def close(self) -> None:
        self._channel.close()


def _status(exc: grpc.RpcError) -> str:
    code = exc.code()  # type: ignore[attr-defined]
    return f"{code.name if code else 'UNKNOWN'}: {exc.details()}"  # type: ignore[attr-defined]
