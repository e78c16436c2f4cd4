"""The model host: serves any :class:`loom.Model` class, given by its import path.

    python -m loom.services.model_host --model loom.models.glass:GlassSubsystem --name glass --port 50061

It serves ``loom.v1.ModelService`` beside the standard health and reflection
services, takes its settings from flags or ``LOOM_*`` environment variables, and
stops gracefully on SIGTERM.  The host holds no state between calls: the solver
does.  All the logic is in :class:`ModelServicer`; ``main`` only wires it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys
import time
from collections.abc import Sequence
from typing import Any

import grpc

from loom import AnalysisError, Model, codec, evaluation
from loom.access import SOLVER
from loom._exceptions import DeclarationError, LoomError, ModelError
from loom.v1 import model_pb2, model_pb2_grpc

from . import _metrics
from ._rpc import rpc
from ._server import (
    Served,
    ServerSecurity,
    add_common_flags,
    configure_logging,
    create_server,
    env_default,
    observe,
    security_from_args,
    serve_until_signalled,
)

log = logging.getLogger("loom.model_host")


def load_model_class(path: str) -> type[Model]:
    """The Model subclass named by ``"package.module:Class"``; DeclarationError if it is not one."""
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr:
        raise DeclarationError(f"{path!r}: a model class is named as 'package.module:Class'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise DeclarationError(f"{path}: cannot import {module_name} ({exc})") from exc
    try:
        cls = getattr(module, attr)
    except AttributeError as exc:
        raise DeclarationError(f"{path}: module {module_name} has no {attr}") from exc
    if not (isinstance(cls, type) and issubclass(cls, Model)):
        raise DeclarationError(f"{path}: {attr} is not a loom.Model subclass")
    return cls


def instantiate(path: str, options: dict[str, Any] | None = None) -> Model:
    """An instance of the class at ``path`` built with ``options``; DeclarationError on any failure."""
    cls = load_model_class(path)
    try:
        return cls(**(options or {}))
    except LoomError:
        raise
    except TypeError as exc:
        raise DeclarationError(f"{path}: bad options {options!r} ({exc})") from exc


class ModelServicer(model_pb2_grpc.ModelServiceServicer):
    """``loom.v1.ModelService`` over one model instance."""

    def __init__(self, model: Model, *, name: str = "") -> None:
        self.model = model
        self.name = name or model.interface.name
        self._interface_pb = codec.interface_to_proto(model.interface)

    @rpc
    def DescribeModel(self, request, context):  # noqa: N802, ANN001
        return model_pb2.DescribeModelResponse(interface=self._interface_pb)

    @rpc(hop=True)  # traced, the solver's span records it; the host's own span only if LOOM_TRACE_HOST_SPANS=true
    def EvaluateModel(self, request, context):  # noqa: N802, ANN001
        started = time.perf_counter()
        try:
            outputs = evaluation.evaluate(self.model, codec.decode_values(request.inputs), who=self.name,
                                          outputs=list(request.outputs))
        except ModelError as exc:
            if _metrics.ON is not None:
                _metrics.ON.evaluation_failures.labels(self.name, exc.reason).inc()
            if not isinstance(exc, AnalysisError):  # a bug in the model: keep its traceback in this host's log
                log.error("%s: %s", self.name, exc.message, exc_info=exc.__cause__ or exc)
            if exc.model != self.name:  # a model raising under another name is still this host's model
                exc = type(exc)(self.name, exc.message.removeprefix(f"{exc.model}: "),
                                metadata={**exc.metadata, "model": self.name})
            raise exc from exc.__cause__
        seconds = time.perf_counter() - started
        if _metrics.ON is not None:
            _metrics.ON.evaluations.labels(self.name).observe(seconds)
        return model_pb2.EvaluateModelResponse(
            outputs=codec.encode_values(self.model.interface, outputs), compute_duration=codec.duration(seconds))



def build_server(model: Model, *, name: str = "", address: str = "127.0.0.1:0", workers: int = 16,
                 security: ServerSecurity | None = None, insecure: bool = False, health_port: int = -1) -> Served:
    """A server of ``model``, not started; with ``security`` it serves only the identities it allows."""
    servicer = ModelServicer(model, name=name)

    def register(server: grpc.Server) -> Sequence[str]:
        model_pb2_grpc.add_ModelServiceServicer_to_server(servicer, server)
        return [model_pb2.DESCRIPTOR.services_by_name["ModelService"].full_name]

    return create_server(address, register, workers=workers, security=security, insecure=insecure,
                         health_port=health_port)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="loom-model-host", description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=env_default("model", ""), help="package.module:Class (env LOOM_MODEL)")
    parser.add_argument("--name", default=env_default("name", ""), help="the model's name in the project")
    parser.add_argument("--options", default=env_default("model_options", "{}"),
                        help="constructor options as JSON (env LOOM_MODEL_OPTIONS)")
    parser.add_argument("--allow", default=env_default("allow", SOLVER),
                        help="with TLS: the identities (certificate names, comma-separated) this host serves "
                             f"(env LOOM_ALLOW; default {SOLVER}); health checks are answered for anyone")
    add_common_flags(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    if not args.model:
        parser.error("--model is required")
    try:
        observe(args, f"loom-model-{args.name or args.model.rpartition(':')[2]}")
        options = json.loads(args.options)
        security = security_from_args(args, allow=[a.strip() for a in args.allow.split(",") if a.strip()],
                                      serves=f"the model host of {args.name or args.model}")
        model = instantiate(args.model, options)
        served = build_server(model, name=args.name, address=f"{args.host}:{args.port}", workers=args.workers,
                              security=security, insecure=args.insecure, health_port=args.health_port)
    except (LoomError, OSError, json.JSONDecodeError) as exc:
        print(f"loom-model-host: {exc}", file=sys.stderr)
        return 2
    log.info("%s (%s) on %s:%d", args.name or model.interface.name, args.model, args.host, served.port)
    serve_until_signalled(served, grace=args.grace, port_file=args.port_file)
    return 0


if __name__ == "__main__":
    sys.exit(main())
