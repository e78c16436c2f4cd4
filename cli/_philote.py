"""``loom philote serve MODEL`` and ``loom philote serve --project``: Loom as a Philote discipline.

:func:`register` adds the ``philote`` command to the ``loom`` parser.  ``serve``
checks everything first (the model loads, every variable has a Philote form, every
unit an OpenMDAO equivalent; for ``--project`` every chosen path is a free input or
an output of the running project) and exits 1 with one line on any problem; then
it prints one readiness line on stdout, ``serving Philote discipline NAME on
HOST:PORT (partials: ...)``, and serves until SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from typing import Any

from loom._exceptions import LoomError


def register(subparsers: Any) -> None:
    """Add ``philote serve`` to the subparsers of the ``loom`` command."""
    p = subparsers.add_parser("philote", help="serve a model, or the running project, as a Philote discipline",
                              description="Loom on Philote's wire (docs/interop.md).")
    sub = p.add_subparsers(dest="philote_command", required=True, metavar="ACTION")
    s = sub.add_parser("serve", help="serve a Loom model, or the running project, as a Philote explicit discipline",
                       description="Serve a Loom model (package.module:Class, or a model of the project file given "
                                   "by --file) or, with --project, the running project's solver as one Philote "
                                   "explicit discipline.")
    s.set_defaults(func=cmd_serve)
    s.add_argument("model", nargs="?", default="", help="package.module:Class, or the name of a model of --file")
    s.add_argument("--file", default="", metavar="PROJECT", help="the project file whose model MODEL names")
    s.add_argument("--options", default="{}", help="the model's constructor options as JSON (with a class path)")
    s.add_argument("--project", action="store_true", help="serve the running project's solver as one discipline")
    s.add_argument("--inputs", default="", metavar="[NAME=]PATH,...",
                   help="with --project: the free inputs the discipline takes (a bare model.param is named "
                        "model__param)")
    s.add_argument("--outputs", default="", metavar="[NAME=]PATH,...", help="with --project: the outputs it gives")
    s.add_argument("--commit", action="store_true",
                   help="with --project: commit each evaluation as a revision (default: dry runs)")
    s.add_argument("--host", default="127.0.0.1", help="the address to bind (default 127.0.0.1)")
    s.add_argument("--port", type=int, default=0, help="the port (default 0: any free one)")
    s.add_argument("--insecure", action="store_true",
                   help="serve on an address other than loopback: Philote's servers take plaintext gRPC with no "
                        "authentication, so anyone who reaches it may evaluate (with --commit: change the project)")
    s.add_argument("--fd-step", type=float, default=None,
                   help="the relative step of finite-difference partials (default 1e-6; a client may set the "
                        "option partials_fd_step)")
    s.add_argument("--fd-form", choices=("central", "forward"), default="central",
                   help="finite-difference form (default central; one-sided at a bound)")


def _model_backend(args: argparse.Namespace):  # noqa: ANN202
    from loom.adapters.philote.server import ModelBackend
    from loom.project import load_project
    from loom.services.model_host import instantiate

    try:
        options = json.loads(args.options)
    except json.JSONDecodeError as exc:
        raise LoomError(f"--options: not JSON ({exc})") from None
    if not isinstance(options, dict):
        raise LoomError("--options: a JSON object of keyword arguments")
    name = ""
    path = args.model
    if ":" not in args.model:
        if not args.file:
            raise LoomError(f"{args.model!r} is not package.module:Class; to serve a model of a project, give "
                            "the project file with --file")
        project = load_project(args.file)
        decl = project.models.get(args.model)
        if decl is None:
            raise LoomError(f"{args.file}: no model {args.model} (models: {', '.join(project.models)})")
        if decl.run is None:
            raise LoomError(f"{args.file}: model {args.model} is served at {decl.address}, not hosted here")
        name, path, options = args.model, decl.run, {**decl.options, **options}
    model = instantiate(path, options)
    return ModelBackend(model, name=name)


def _project_backend(args: argparse.Namespace):  # noqa: ANN202
    from loom.adapters.philote.server import ProjectBackend, parse_selection

    from ._up import service_client

    inputs = parse_selection(args.inputs, "--inputs")
    outputs = parse_selection(args.outputs, "--outputs")
    client = service_client(args, "philote")  # in a secured project the bridge acts as `philote`
    try:
        return ProjectBackend(client, inputs, outputs, commit=args.commit)
    except LoomError:
        client.close()
        raise


def cmd_serve(args: argparse.Namespace) -> int:
    """``loom philote serve``."""
    from loom.adapters.philote.server import DEFAULT_FD_STEP, build_server
    from loom.services._server import is_loopback, wait_for_signals

    if args.project == bool(args.model):
        raise LoomError("give a MODEL to serve, or --project (not both)")
    if not args.project and (args.inputs or args.outputs or args.commit):
        raise LoomError("--inputs, --outputs and --commit go with --project")
    if args.project and (args.file or args.options != "{}"):
        raise LoomError("--file and --options go with a MODEL, not --project")
    if not is_loopback(args.host) and not args.insecure:
        raise LoomError(f"refusing to serve on {args.host}: Philote is plaintext gRPC without authentication; "
                        "serve on loopback, or pass --insecure")
    if not 0 <= args.port < 65536:
        raise LoomError(f"--port {args.port}: not from 0 to 65535")
    backend = _project_backend(args) if args.project else _model_backend(args)
    fd_step = DEFAULT_FD_STEP if args.fd_step is None else args.fd_step
    host = f"[{args.host}]" if ":" in args.host else args.host
    served = build_server(backend, address=f"{host}:{args.port}", fd_step=fd_step, fd_form=args.fd_form)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    served.server.start()
    what = "project" if args.project else "model"
    print(f"serving Philote discipline {backend.name} ({what}: {len(backend.inputs)} inputs, "
          f"{len(backend.outputs)} outputs) on {args.host}:{served.port} "
          f"(partials: {served.servicer.partials_method})", flush=True)
    wait_for_signals(stop)  # (not stop.wait(): a signal that lands on a gRPC thread would never wake it)
    served.server.stop(grace=2.0).wait()
    if args.project:
        backend.client.close()
    return 0
