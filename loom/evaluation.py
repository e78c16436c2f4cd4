"""One checked evaluation of a model, and the port the engine calls models through.

Every model call in Loom goes through the same checks, wherever the model runs:

- :func:`check_inputs` — the inputs a caller sends, against the interface
  (every bad entry named; missing ones take their defaults);
- :func:`evaluate` — the model hosted in this process: inputs checked, the
  model called, its result checked by :func:`check_outputs`; the model host and
  :class:`LocalModelClient` both use it, so a model behaves the same in-process
  and over gRPC;
- :func:`check_reply` — what came back from a model *anywhere*, whoever wrote
  its host: every output asked for present, no unknown names, the declared type,
  shape, unit and bounds, finite numbers.  The engine applies it to every reply
  (DESIGN principle 7), so a host in another language that leaves an output out
  fails the propagation instead of committing the old value.

:class:`ModelClient` is the engine's port to a model; the gRPC implementations
are in :mod:`loom.client`, the in-process one here.
"""

from __future__ import annotations

import abc
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from ._exceptions import InvalidReply, LoomError, ModelError, ValidationError
from .model import Model
from .types import Interface
from .values import check_value, normalize


def check_inputs(interface: Interface, inputs: Mapping[str, Any], *, who: str) -> dict[str, Any]:
    """Every input, normalized and checked; defaults fill the missing ones.

    Raises ValidationError listing every bad entry (unknown names,
    outputs sent as inputs, wrong types, bounds, choices, shapes).
    """
    problems: list[str] = []
    out: dict[str, Any] = {}
    for name, value in inputs.items():
        if name not in interface:
            problems.append(f"{who}.{name}: no such input")
            continue
        spec = interface[name]
        if not spec.is_input:
            problems.append(f"{who}.{name}: is an output, not an input")
            continue
        try:
            v = normalize(spec, value)
        except (TypeError, ValueError) as exc:
            problems.append(f"{who}.{name}: {exc}")
            continue
        problems.extend(check_value(spec, v, path=f"{who}.{name}"))
        out[name] = v
    for spec in interface.inputs:
        out.setdefault(spec.name, spec.default)
    if problems:
        raise ValidationError(problems)
    return out


def check_wanted(interface: Interface, wanted: Collection[str], *, who: str) -> None:
    """ValidationError unless every name in ``wanted`` is an output."""
    bad = [f"{who}.{name}: no such output" for name in wanted
           if name not in interface or interface[name].is_input]
    if bad:
        raise ValidationError(bad)


def _reply_problems(interface: Interface, outputs: Mapping[str, Any], *, who: str, wanted: Collection[str]) -> tuple[list[str], dict[str, Any]]:
    declared = interface.output_names
    asked = set(wanted) if wanted else declared
    problems = [f"{who}.{name}: missing from the reply" for name in interface.output_order
                if name in asked and name not in outputs]
    result: dict[str, Any] = {}
    for name, value in outputs.items():
        if name not in interface or interface[name].is_input:
            problems.append(f"{who}.{name}: no such output")
            continue
        spec = interface[name]
        try:
            v = normalize(spec, value)
        except (TypeError, ValueError) as exc:
            problems.append(f"{who}.{name}: {exc}")
            continue
        bad = check_value(spec, v, path=f"{who}.{name}")
        if bad:
            problems.extend(bad)
        elif name in asked:
            result[name] = v
    return problems, result


def check_outputs(interface: Interface, outputs: Any, *, who: str, wanted: Sequence[str] = ()) -> dict[str, Any]:
    """A model's own result (from ``evaluate``), normalized, checked, cut to ``wanted`` if given.

    ModelError naming every output that is not what the model declared: a bug in
    the model, reported before anything leaves its process.
    """
    if not isinstance(outputs, Mapping):
        raise ModelError(who, f"evaluate() returned {type(outputs).__name__}, not a dict of outputs")
    problems, result = _reply_problems(interface, outputs, who=who, wanted=wanted)
    if problems:
        raise ModelError(who, f"evaluate() returned wrong outputs: {'; '.join(problems)}",
                         metadata={f"problem_{i}": p for i, p in enumerate(problems)})
    return result


def check_reply(interface: Interface, outputs: Mapping[str, Any], *, who: str,
                wanted: Collection[str] = ()) -> dict[str, Any]:
    """A reply from a model's host, checked against the interface the caller bound.

    Returns the outputs asked for (every output when ``wanted`` is empty),
    normalized.  Raises :class:`InvalidReply` naming the model, every bad output
    and what is wrong with it; the caller must not use any of the reply then.
    """
    problems, result = _reply_problems(interface, outputs, who=who, wanted=wanted)
    if problems:
        first = problems[0].partition(": ")[0]
        raise InvalidReply(who, f"invalid reply: {'; '.join(problems)}",
                           metadata={"output": first, **{f"problem_{i}": p for i, p in enumerate(problems)}})
    return result


def evaluate(model: Model, inputs: Mapping[str, Any], *, who: str, outputs: Sequence[str] = ()) -> dict[str, Any]:
    """``model`` evaluated for ``inputs`` with every check on both sides.

    Raises ValidationError for bad inputs, the model's own LoomError (an
    AnalysisError, say) as it is, and ModelError for anything else it raises or
    a result that is not what it declared.
    """
    interface = model.interface
    checked = check_inputs(interface, inputs, who=who)
    wanted = list(outputs)
    check_wanted(interface, wanted, who=who)
    try:
        result = model.evaluate_outputs(checked, wanted) if wanted else model.evaluate(checked)
    except LoomError:
        raise
    except Exception as exc:  # a bug in the model: report it by name, keep going
        raise ModelError(who, f"evaluate() raised {type(exc).__name__}: {exc}") from exc
    return check_outputs(interface, result, who=who, wanted=wanted)


class ModelClient(abc.ABC):
    """The engine's port to one model, wherever it runs.

    ``evaluate`` returns the reply as it came, decoded to Python values (whose
    types say what was sent); the engine checks it with :func:`check_reply`
    against the interface it bound, so no implementation need be trusted.
    """

    name: str

    @abc.abstractmethod
    def describe(self) -> Interface:
        """The model's interface."""

    @abc.abstractmethod
    def evaluate(self, inputs: Mapping[str, Any], *, timeout: float | None = None,
                 outputs: Sequence[str] = ()) -> dict[str, Any]:
        """The model's reply for ``inputs`` (each in its unit); raises a LoomError naming the model."""

    def close(self) -> None:
        """Release the connection, if any."""


class LocalModelClient(ModelClient):
    """A model instance in this process, behind the same checks as the model host."""

    def __init__(self, model: Model, *, name: str = "") -> None:
        self.model = model
        self.name = name or model.interface.name

    def describe(self) -> Interface:
        return self.model.interface

    def evaluate(self, inputs: Mapping[str, Any], *, timeout: float | None = None,
                 outputs: Sequence[str] = ()) -> dict[str, Any]:
        return evaluate(self.model, inputs, who=self.name, outputs=outputs)
