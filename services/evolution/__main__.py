"""``python -m loom.services.evolution --solver ADDR --state-dir DIR --port N``: serve until SIGTERM.

In a secured project (``--project`` with a ``security:`` section, or the TLS
flags) the service serves mutual TLS, and a token port with ``--token-port``;
it calls the solver as its own identity (``evolution``: its certificate), so
the project's grants say what it may commit; committing needs the caller's
``evolve`` permission.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from loom._exceptions import LoomError
from loom.client import SolverClient
from loom.models.evolution import Workbench
from loom.project import load_project

from .._server import (
    observe,
    ServerSecurity,
    add_common_flags,
    add_token_flags,
    configure_logging,
    default_from_project,
    env_default,
    security_from_args,
    serve_until_signalled,
)
from ._network import SolverNetwork
from ._servicer import authorizer, build_server
from ._store import SqliteSessionStore

log = logging.getLogger("loom.evolution")
#: The identity of the evolution service's certificate.
IDENTITY = "evolution"


def _security(args: argparse.Namespace) -> tuple[ServerSecurity | None, str]:
    """The service's security, and the name of the solver's identity."""
    project = load_project(args.project) if args.project else None
    sec = project.security if project is not None else None
    if project is not None:
        default_from_project(args, project.security_dir, IDENTITY)
    security = security_from_args(args, serves="the evolution service")
    if security is None:
        return None, "solver"
    if sec is None:
        raise LoomError("the evolution service has TLS flags but no --project with a security: section saying who "
                        "may commit")
    return dataclasses.replace(security, authorize=authorizer(sec)), sec.solver


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="loom-evolution", description="Serve loom.evolution.v1.EvolutionService.")
    parser.add_argument("--solver", default=env_default("solver", ""), help="the solver's host:port (env LOOM_SOLVER)")
    parser.add_argument("--project", default=env_default("project", ""),
                        help="the project file, for its security: section (env LOOM_PROJECT)")
    parser.add_argument("--state-dir", default=env_default("evolution_state_dir", ".loom/evolution"),
                        help="folder of the sessions' SQLite file (env LOOM_EVOLUTION_STATE_DIR)")
    add_common_flags(parser)
    add_token_flags(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    if not args.solver:
        parser.error("--solver is required")
    try:
        security, solver_name = _security(args)
        observe(args, "loom-evolution")  # with the TLS files the project gave, for the metrics port
        client = SolverClient(args.solver, credentials=security.credentials if security else None,
                              server_name=solver_name)
        client.wait_ready(timeout=30.0)
        network = SolverNetwork(client)
        state = Path(args.state_dir)
        store = SqliteSessionStore.in_folder(state)
        workbench = Workbench(network, store, scratch_dir=state)
        served = build_server(workbench, address=f"{args.host}:{args.port}", workers=args.workers, security=security,
                              insecure=args.insecure, health_port=args.health_port, token_port=args.token_port)
    except (LoomError, OSError) as exc:
        print(f"loom-evolution: {exc}", file=sys.stderr)
        return 2

    def stop() -> None:
        network.close()
        store.close()

    log.info("evolution service for the solver at %s, sessions in %s", args.solver, store.path)
    serve_until_signalled(served, grace=args.grace, port_file=args.port_file, on_stop=stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
