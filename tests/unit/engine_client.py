"""A SolverClient stand-in over an in-process Engine: what scenario runs call, without a network.

Only the calls :class:`loom.scenario.Runner` makes: describe, head, get_values, get,
propagate and revert, with the same results the gRPC client gives.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from loom.client import ProjectInfo
from loom.evaluation import LocalModelClient
from loom.journal import Journal
from loom.project import bind, load_project
from loom.services.model_host import instantiate
from loom.solver import Engine
from loom.v1 import solver_pb2


class EngineClient:
    def __init__(self, project_file: Path, journal: Path) -> None:
        project = load_project(project_file)
        models = {name: instantiate(decl.run, decl.options) for name, decl in project.models.items()}
        bound = bind(project, {name: m.interface for name, m in models.items()})
        self.engine = Engine(bound, {n: LocalModelClient(m, name=n) for n, m in models.items()}, Journal(journal))
        self.engine.initial_solve()
        self.bound = bound

    def close(self) -> None:
        self.engine.close()

    def describe(self, *, refresh: bool = False) -> ProjectInfo:
        b = self.bound
        return ProjectInfo(name=b.project.name, project_file=str(b.project.path), models=dict(b.interfaces),
                           addresses={}, runs={}, connections=list(b.connections),
                           loops=[tuple(lp) for lp in b.graph.loops()], free_inputs=list(b.free_inputs),
                           head_revision=self.engine.head, settings=solver_pb2.SolverSettings())

    def head(self) -> int:
        return self.engine.head

    def get_values(self, paths: Sequence[str] = (), *, revision: int | None = None,
                   blob_data: bool = False) -> tuple[int, dict[str, tuple[Any, str]]]:
        rev, values = self.engine.values(paths, revision=revision)
        return rev, {p: (v, self.engine.spec(p).unit) for p, v in values.items()}

    def get(self, paths: Sequence[str] = (), *, revision: int | None = None, blob_data: bool = False) -> dict:
        return {p: v for p, (v, _) in self.get_values(paths, revision=revision)[1].items()}

    def propagate(self, changes: Mapping[str, Any], *, author: str = "", message: str = "",
                  base_revision: int | None = None, on_event=None, **_: Any):  # noqa: ANN001, ANN201
        return self.engine.propagate(dict(changes), author=author, message=message, base_revision=base_revision)

    def revert(self, revision: int, *, author: str = "", base_revision: int | None = None):  # noqa: ANN201
        outcome = self.engine.revert(revision, author=author, base_revision=base_revision)
        return outcome if outcome.changes else None  # as the solver answers: no revision when nothing changed
