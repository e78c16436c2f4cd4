"""A model host on the generated stubs alone: no loom.Model, no model host, no codec.

    python bare_host.py [--mode MODE] [--port-file FILE] [--port 0]

The same model and the same modes as the Node host (hosts/node/host.js): "Sum",
a row of n pieces of length a, total = a * n and span = [0, a * n]. Every mode
answers correctly while a is at its default (360 mm), so the initial solve
succeeds; once a is set to anything else, the reply breaks the contract as
--mode says (ok, omit, text, nan, out_of_bounds, unknown, wrong_shape). Beside
the model, grpcio-health-checking's servicer answers SERVING.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time
from concurrent import futures

import grpc
from google.protobuf import duration_pb2
from grpc_health.v1 import health, health_pb2, health_pb2_grpc

from loom.v1 import model_pb2, model_pb2_grpc
from loom.v1 import parameter_pb2 as pb

MODES = ("ok", "omit", "text", "nan", "out_of_bounds", "unknown", "wrong_shape")
A_DEFAULT = 360.0  # mm
N_DEFAULT = 2
TOTAL_MAXIMUM = 1e6  # mm

INTERFACE = pb.Interface(
    name="Sum", version="1.0.0-bare",
    description="A row of n pieces of length a: its total length a * n and its span [0, a * n].",
    parameters=[
        pb.ParameterSpec(name="a", type=pb.VALUE_TYPE_REAL, unit="mm", minimum=0, causality=pb.CAUSALITY_INPUT,
                         default=pb.Value(real=A_DEFAULT), description="Length of one piece."),
        pb.ParameterSpec(name="n", type=pb.VALUE_TYPE_INTEGER, minimum=1, causality=pb.CAUSALITY_INPUT,
                         default=pb.Value(integer=N_DEFAULT), description="Number of pieces."),
        pb.ParameterSpec(name="total", type=pb.VALUE_TYPE_REAL, unit="mm", minimum=0, maximum=TOTAL_MAXIMUM,
                         causality=pb.CAUSALITY_OUTPUT, description="Length of the row, a * n."),
        pb.ParameterSpec(name="span", type=pb.VALUE_TYPE_ARRAY, unit="mm", shape=[2], causality=pb.CAUSALITY_OUTPUT,
                         description="Where the row starts and ends: [0, a * n]."),
    ],
    dependencies=[pb.Dependency(output="total", inputs=["a", "n"]),
                  pb.Dependency(output="span", inputs=["a", "n"])],
)


def evaluate(mode: str, a: float, n: int) -> dict[str, pb.Value]:
    total = a * n
    outputs = {"total": pb.Value(real=total), "span": pb.Value(array=pb.RealArray(shape=[2], data=[0, total]))}
    if a == A_DEFAULT:  # the initial solve: always correct
        return outputs
    if mode == "omit":
        del outputs["total"]
    elif mode == "text":
        outputs["total"] = pb.Value(text=str(total))
    elif mode == "nan":
        outputs["total"] = pb.Value(real=float("nan"))
    elif mode == "out_of_bounds":
        outputs["total"] = pb.Value(real=2 * TOTAL_MAXIMUM)
    elif mode == "unknown":
        outputs["bogus"] = pb.Value(real=total)
    elif mode == "wrong_shape":
        outputs["span"] = pb.Value(array=pb.RealArray(shape=[3], data=[0, total / 2, total]))
    return outputs


class SumServicer(model_pb2_grpc.ModelServiceServicer):
    def __init__(self, mode: str) -> None:
        self.mode = mode

    def DescribeModel(self, request, context):  # noqa: N802, ANN001
        return model_pb2.DescribeModelResponse(interface=INTERFACE)

    def EvaluateModel(self, request, context):  # noqa: N802, ANN001
        started = time.perf_counter()
        expected = {"a": "real", "n": "integer"}
        values = {"a": A_DEFAULT, "n": N_DEFAULT}
        problems = []
        for name, value in request.inputs.items():
            kind = value.WhichOneof("kind")
            if name not in expected:
                problems.append(f"{name}: no such input")
            elif kind != expected[name]:
                problems.append(f"{name}: expected {expected[name]}, got {kind}")
            else:
                values[name] = getattr(value, kind)
        if problems:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "; ".join(problems))
        outputs = evaluate(self.mode, values["a"], values["n"])
        spent = duration_pb2.Duration()
        spent.FromNanoseconds(round((time.perf_counter() - started) * 1e9))
        return model_pb2.EvaluateModelResponse(outputs=outputs, compute_duration=spent)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", choices=MODES, default="ok")
    parser.add_argument("--port-file", default="")
    parser.add_argument("--port", type=int, default=0)
    args = parser.parse_args()

    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    model_pb2_grpc.add_ModelServiceServicer_to_server(SumServicer(args.mode), server)
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    for service in ("", "loom.v1.ModelService"):
        health_servicer.set(service, health_pb2.HealthCheckResponse.SERVING)
    port = server.add_insecure_port(f"127.0.0.1:{args.port}")
    server.start()
    if args.port_file:
        with open(f"{args.port_file}.tmp", "w") as f:
            f.write(f"{port}\n")
        os.replace(f"{args.port_file}.tmp", args.port_file)
    print(f"Sum (mode {args.mode}) serving on 127.0.0.1:{port}", flush=True)

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    stop.wait()
    server.stop(grace=2).wait()


if __name__ == "__main__":
    main()
