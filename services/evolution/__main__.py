"""``python -m loom.services.evolution --solver ADDR --state-dir DIR --port N``: serve until SIGTERM."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from loom._exceptions import LoomError
from loom.client import SolverClient
from loom.models.evolution import Workbench

from .._server import add_common_flags, configure_logging, env_default, serve_until_signalled
from ._network import SolverNetwork
from ._servicer import build_server
from ._store import SqliteSessionStore

log = logging.getLogger("loom.evolution")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="loom-evolution", description="Serve loom.evolution.v1.EvolutionService.")
    parser.add_argument("--solver", default=env_default("solver", ""), help="the solver's host:port (env LOOM_SOLVER)")
    parser.add_argument("--state-dir", default=env_default("evolution_state_dir", ".loom/evolution"),
                        help="folder of the sessions' SQLite file (env LOOM_EVOLUTION_STATE_DIR)")
    add_common_flags(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    if not args.solver:
        parser.error("--solver is required")
    try:
        client = SolverClient(args.solver)
        client.wait_ready(timeout=30.0)
        network = SolverNetwork(client)
        state = Path(args.state_dir)
        store = SqliteSessionStore.in_folder(state)
        workbench = Workbench(network, store, scratch_dir=state)
        server, port, health = build_server(workbench, address=f"{args.host}:{args.port}", workers=args.workers)
    except (LoomError, OSError) as exc:
        print(f"loom-evolution: {exc}", file=sys.stderr)
        return 2

    def stop() -> None:
        network.close()
        store.close()

    log.info("evolution service for the solver at %s, sessions in %s", args.solver, store.path)
    serve_until_signalled(server, health, grace=args.grace, port=port, port_file=args.port_file, on_stop=stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
