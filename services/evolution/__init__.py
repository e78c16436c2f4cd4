"""The evolution service: interactive form synthesis as a peer of the project's models.

    python -m loom.services.evolution --solver 127.0.0.1:50051 --state-dir .loom/evolution --port 50070

It serves ``loom.evolution.v1.EvolutionService`` beside health and reflection, over a
:class:`loom.models.evolution.Workbench` wired to the running project's solver
(:class:`SolverNetwork`, through the client SDK) and to an SQLite file in its
state folder (:class:`SqliteSessionStore`), so sessions survive a restart.
:class:`EvolutionClient` is the client.  See docs/evolution.md.
"""

from ._network import SolverNetwork
from ._servicer import EvolutionServicer, build_server
from ._store import SqliteSessionStore
from .client import EvolutionClient

__all__ = ["EvolutionClient", "EvolutionServicer", "SolverNetwork", "SqliteSessionStore", "build_server"]
