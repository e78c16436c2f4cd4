"""``loom web``: the workbench in the browser, against the running project (docs/web.md).

    loom web                         http://127.0.0.1:8765/ : the project, the door in 3-D, evolution
    loom web --port 0                any free port (the address is printed)
    loom web --host 10.0.0.5 --https-cert web.crt --https-key web.key    off loopback: TLS only

The solver is found as every command finds it (--solver, LOOM_SOLVER, the run folder),
with the caller's credentials (--tls-*, --token-file, LOOM_TOKEN); the evolution service
as `loom evolve` finds it (--evolution, LOOM_EVOLUTION, `loom evolve serve`'s run file),
when a page first asks for it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from loom._exceptions import LoomError

DEFAULT_PORT = 8765


def cmd_web(args) -> int:  # noqa: ANN001
    from loom.services.web import Backend, check_bind, serve

    from ._evolve import _client as evolution_client
    from ._up import solver_client

    check_bind(args.host, args.https_cert, args.https_key)  # before anything is reached
    solver = solver_client(args)
    try:
        info = solver.describe()
    except LoomError:
        solver.close()
        raise
    genes = Path(args.genes) if args.genes else Path(info.project_file).parent / "genes.yaml"
    genes_yaml = ""
    if args.genes or genes.exists():
        try:
            genes_yaml = genes.read_text(encoding="utf-8")
        except OSError as exc:
            solver.close()
            raise LoomError(f"--genes {genes}: {exc.strerror}") from None
    backend = Backend(solver, lambda: evolution_client(args), genes_yaml=genes_yaml,
                      genes_name=genes.name if genes_yaml else "", author=args.author)

    def announce(url: str) -> None:
        print(f"loom web: serving {info.name} at {url} (Ctrl-C stops it)", flush=True)

    try:
        serve(backend, host=args.host, port=args.port, tls_cert=args.https_cert, tls_key=args.https_key,
              announce=announce)
    except KeyboardInterrupt:
        pass
    sys.stdout.flush()
    return 0


def register(sub) -> None:  # noqa: ANN001
    p = sub.add_parser("web", help="the workbench in the browser: the project live, the door in 3-D, evolution",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=cmd_web)
    p.add_argument("--host", default="127.0.0.1", help="the address to serve on (default 127.0.0.1; any other "
                                                       "needs --https-cert and --https-key)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"the port (default {DEFAULT_PORT}; 0: any free one)")
    p.add_argument("--https-cert", default="", help="the web server's TLS certificate (PEM)")
    p.add_argument("--https-key", default="", help="its key (PEM)")
    p.add_argument("--genes", default="", help="the gene spec the evolution page starts sessions with (default: "
                                               "genes.yaml beside the project file, if there is one)")
    p.add_argument("--evolution", default="", help="the evolution service's host:port (env LOOM_EVOLUTION; "
                                                   "default: the one `loom evolve serve` started)")
    p.add_argument("--author", default="web", help="the author the journal records when the project is not secured")
