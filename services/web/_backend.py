"""What the web server talks to: the project's solver and its evolution service, over gRPC, as plain Python.

The browser never reaches gRPC: every call goes through a :class:`Backend`, which holds
a :class:`loom.client.SolverClient` (with the caller's credentials) and finds the
evolution service when it is asked for it (it may be started after `loom web`).
Values become JSON here: numbers, truth values, text, arrays as nested lists, blobs
as their media type and size (their bytes only by :meth:`Backend.blob`).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from loom._exceptions import LoomError, NotFoundError
from loom.client import SolverClient
from loom.events import Committed, Event, Failed, LoopIteration, ModelFinished, ModelStarted, ValueChange
from loom.types import Blob, Causality, ValueType

from ..evolution.client import EvolutionClient


class FieldError(LoomError):
    """A request's field is missing or wrong: the page is told which (``field``) and why (HTTP 400)."""

    reason = "INVALID_REQUEST"

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}", metadata={"field": field})
        self.field = field


def json_value(value: Any) -> Any:
    """A parameter's value as JSON: arrays as nested lists, blobs as {blob, size}, non-finite reals as text."""
    if isinstance(value, Blob):
        return {"blob": value.media_type, "size": value.size_bytes, "sha256": value.sha256}
    if isinstance(value, np.ndarray):
        return [json_value(v) for v in value.tolist()] if value.ndim else json_value(value.item())
    if isinstance(value, list | tuple):
        return [json_value(v) for v in value]
    if isinstance(value, np.generic):
        return json_value(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def change_json(c: ValueChange) -> dict[str, Any]:
    return {"path": c.path, "old": json_value(c.old), "new": json_value(c.new), "unit": c.unit}


def event_json(event: Event) -> dict[str, Any]:
    """One propagation event as the page animates it."""
    if isinstance(event, ModelStarted):
        return {"kind": "started", "model": event.model, "iteration": event.iteration}
    if isinstance(event, ModelFinished):
        return {"kind": "finished", "model": event.model, "seconds": event.seconds, "iteration": event.iteration,
                "changed": [{"path": p, "value": json_value(v), "unit": u} for p, v, u in event.changed]}
    if isinstance(event, LoopIteration):
        return {"kind": "loop", "models": list(event.models), "iteration": event.iteration,
                "residual": event.residual}
    if isinstance(event, Committed):
        return {"kind": "committed", "revision": event.revision, "dry_run": event.dry_run,
                "seconds": event.seconds, "evaluated_models": list(event.evaluated_models),
                "changes": [change_json(c) for c in event.changes]}
    assert isinstance(event, Failed)
    return {"kind": "failed", "message": event.error.message, "reason": event.error.reason,
            "model": event.error.metadata.get("model", "")}


def revision_json(r: Any) -> dict[str, Any]:  # noqa: ANN401 (a loom.client.Revision)
    return {"revision": r.revision, "commit_time": r.commit_time.isoformat() + "Z", "author": r.author,
            "message": r.message, "change_set": {p: json_value(v) for p, v in r.change_set.items()},
            "typed": dict(r.typed), "change_count": r.change_count, "timings": dict(r.timings),
            "starts": dict(r.starts), "evaluations": dict(r.evaluations),
            "changes": [change_json(c) for c in r.changes]}


class Backend:
    """The solver (``solver``) and a way to reach the evolution service (``evolution``: a factory that returns a
    client, or raises LoomError saying why there is none)."""

    def __init__(self, solver: SolverClient, evolution: Callable[[], EvolutionClient] | None = None,
                 *, genes_yaml: str = "", genes_name: str = "", author: str = "web") -> None:
        self.solver = solver
        self._evolution_factory = evolution
        self._evolution: EvolutionClient | None = None
        self._lock = threading.Lock()
        self.genes_yaml = genes_yaml
        self.genes_name = genes_name
        self.author = author

    def close(self) -> None:
        if self._evolution is not None:
            self._evolution.close()
        self.solver.close()

    # -- the project ------------------------------------------------------------------------------------------------
    def project(self) -> dict[str, Any]:
        info = self.solver.describe(refresh=True)
        models = {}
        for name, iface in info.models.items():
            params = []
            for p in iface.parameters:
                path = f"{name}.{p.name}"
                role = "output" if p.causality is Causality.OUTPUT else (
                    "input" if path in info.free_inputs else "driven")
                params.append({"name": p.name, "path": path, "role": role, "type": p.type.name.lower(),
                               "unit": p.unit, "minimum": p.minimum, "maximum": p.maximum, "choices": list(p.choices),
                               "shape": list(p.shape), "default": json_value(p.default),
                               "description": p.description, "media_type": p.media_type})
            models[name] = {"version": iface.version, "address": info.addresses[name], "parameters": params,
                            "dependencies": {k: list(v) for k, v in iface.dependencies.items()}}
        return {"name": info.name, "project_file": info.project_file, "head_revision": info.head_revision,
                "models": models, "loops": [list(lp) for lp in info.loops], "free_inputs": info.free_inputs,
                "connections": [{"target": c.target, "sources": list(c.sources), "expression": c.expression}
                                for c in info.connections]}

    def values(self, revision: int | None) -> dict[str, Any]:
        rev, values = self.solver.get_values(revision=revision)
        return {"revision": rev, "values": {p: {"value": json_value(v), "unit": u} for p, (v, u) in values.items()}}

    def blob(self, path: str, revision: int | None) -> Blob:
        spec = self.solver.describe().find(path)
        if spec is None:
            raise NotFoundError(f"path: {path!r} is not a parameter of the project", metadata={"field": "path"})
        if spec.type is not ValueType.BLOB:
            raise FieldError("path", f"{path} is a {spec.type.name.lower()}, not a blob")
        _, values = self.solver.get_values([path], revision=revision, blob_data=True)
        value = values[path][0]
        if not isinstance(value, Blob):
            raise NotFoundError(f"{path} has no value at revision {revision if revision is not None else 'head'}",
                                metadata={"field": "path"})
        return value

    def propagate(self, changes: dict[str, Any], *, dry_run: bool, base_revision: int | None, message: str,
                  on_event: Callable[[Event], None]) -> dict[str, Any]:
        result = self.solver.propagate(changes, author=self.author, message=message, dry_run=dry_run,
                                       base_revision=base_revision, on_event=on_event)
        return {"revision": result.revision, "dry_run": result.dry_run, "seconds": result.seconds,
                "evaluated_models": result.evaluated_models, "changes": [change_json(c) for c in result.changes]}

    def log(self, limit: int) -> list[dict[str, Any]]:
        return [revision_json(r) for r in self.solver.log(limit=limit, include_changes=True)]

    def diff(self, a: int, b: int | None) -> list[dict[str, Any]]:
        return [change_json(c) for c in self.solver.diff(a, b)]

    def revert(self, revision: int, base_revision: int | None) -> dict[str, Any] | None:
        r = self.solver.revert(revision, author=self.author, base_revision=base_revision)
        return None if r is None else revision_json(r)

    # -- evolution --------------------------------------------------------------------------------------------------
    def evolution(self) -> EvolutionClient:
        with self._lock:
            if self._evolution is None:
                if self._evolution_factory is None:
                    raise LoomError("no evolution service was given to `loom web`")
                self._evolution = self._evolution_factory()
            return self._evolution
