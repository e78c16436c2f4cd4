"""Fuzzing: seeded random and mutated requests to every RPC of the solver, a model host and the evolution
service over real gRPC, and mutated project files, scenarios, gene specs and CLI calls.

For each request: a reply within DEADLINE seconds, a status code in ALLOWED (never UNKNOWN, never INTERNAL:
the fuzz project's models cannot fail, so every failure is the input's), error metadata small enough to reach
the client, and — after every refusal — the solver's head revision and values, the evolution service's sessions
and the fuzzed session's log exactly as before.  ``LOOM_FUZZ_REQUESTS`` (default 10000) and ``LOOM_FUZZ_SEED``
(default 9) set the run; a summary table (requests and codes per RPC) is printed.
"""

from __future__ import annotations

import collections
import functools
import os
import random
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
import pytest
from google.protobuf import descriptor as D
from google.protobuf.message import Message

from loom import LoomError, ProjectError, ValidationError
from loom._status import error_info
from loom.evolution.v1 import evolution_pb2 as epb
from loom.evolution.v1 import evolution_pb2_grpc
from loom.models.evolution import load_spec
from loom.project import bind, load_project
from loom.scenario import load_scenario
from loom.services import supervisor
from loom.services.evolution import EvolutionClient
from loom.v1 import model_pb2, model_pb2_grpc, parameter_pb2, solver_pb2, solver_pb2_grpc

from .conftest import EXAMPLES, PROJECTS, cli_env

pytestmark = pytest.mark.integration

PROJECT = PROJECTS / "fuzz.yaml"
REQUESTS = int(os.environ.get("LOOM_FUZZ_REQUESTS", "10000"))
SEED = int(os.environ.get("LOOM_FUZZ_SEED", "9"))
#: Seconds a service has to answer one request.
DEADLINE = 2.0
#: Seconds a WatchRevisions stream is watched: it never ends by itself, so its deadline is its end.
WATCH = 0.2
C = grpc.StatusCode
ALLOWED = {C.OK, C.INVALID_ARGUMENT, C.NOT_FOUND, C.ABORTED, C.FAILED_PRECONDITION, C.OUT_OF_RANGE}
#: What a file or CLI fuzz case may raise or exit with.
FILE_CASES = 1500
CLI_CASES = 12

SPEC = textwrap.dedent("""
    name: fuzz
    groups: {g: {mirrored: true}}
    genes:
      - {path: probe.length, scale: 5, bounds: [0, 1000]}
      - {path: "probe.points[0,0]", scale: 0.5, bounds: [-10, 10]}
      - {path: "probe.points[2,1]", scale: 0.5, bounds: [-10, 10], group: g}
      - {path: "probe.points[1,1]", scale: 0.5, bounds: [-10, 10], group: g, sign: -1}
      - {path: sink.gain, scale: 1, bounds: [-100, 100]}
    verdicts: [sink.result, probe.summary]
    constraints: ["sink.result <= 1e6", "probe.area >= 0 m**2"]
    on_violation: resample
    max_resamples: 2
    """).lstrip()

FREE = ["probe.length", "probe.count", "probe.flag", "probe.label", "probe.mode", "probe.points", "probe.curve",
        "probe.note", "sink.gain"]
PATHS = [*FREE, "probe.area", "probe.total", "probe.summary", "sink.area_cm", "sink.scaled", "sink.result",
         "probe", "sink", "nope.x", "probe.nope", "probe.", ".x", "probe..length", "", " ", "probe.length[0]",
         "p" * 5000, "probe.léngth", "probe.length\x00", "probe.\u202elength"]
UNITS = ["", "mm", "m", "cm", "km", "in", "ft", "m**2", "s", "kg", "degC", "EUR", "m**9**9**9", "m" * 60_000,
         "1/0", "m**0", "m**65", "m^(2*40)", "((10**60)**60)**60 m", "(-8)**0.5", "m)", "m**", "%", "mm mm",
         "*".join(["m"] * 3000), "dimensionless", "nan", "inf", "meter/second", "\x00", "m" + "(" * 200]
TEXTS = ["4.5 mm", "9**9**9 m", "3 mmm", "1e400 m", "nan", "12", "", "a", "b", "c", "d", "x" * 10_000,
         "2**64 mm", "1/0 m", "3 m**0", "0x10 mm", "  7  ", "1,000 mm", "∞", "NaN mm", "-0 mm"]
REALS = [0.0, -0.0, 1.0, -1.0, 0.5, 12.0, 999.0, 1000.0, 1000.0001, -1e-300, 1e23, 1e308, -1e308,
         float("inf"), float("-inf"), float("nan"), 5e-324, 2.0 ** 63, 100.0, 101.0]
INTS = [0, 1, -1, 2, 7, 8, 9, 50, 100, 101, 1000, 2 ** 31 - 1, -2 ** 31, 2 ** 63 - 1, -2 ** 63, 10 ** 12]
LAUGHS = "".join(f"l{i}: &l{i} [{', '.join([f'*l{i - 1}' if i else 'lol'] * 9)}]\n" for i in range(9))


@dataclass
class Pools:
    """What string fields are drawn from, by field name; ids and refs grow as the run makes them."""

    sessions: list[str] = field(default_factory=list)
    tokens: list[str] = field(default_factory=lambda: ["", "x", "AAAA", "0" * 300, "bm90IGEgdG9rZW4="])

    def string(self, rng: random.Random, name: str) -> str:
        if name in ("path", "paths", "outputs", "target", "sources", "verdicts"):
            return rng.choice(PATHS)
        if name == "unit":
            return rng.choice(UNITS) if rng.random() < 0.6 else ""
        if name == "session_id":
            return rng.choice(self.sessions + ["", "nope", "0" * 12, "x" * 3000])
        if name in ("variant", "parents"):
            return rng.choice(["0", "1", "8", "9", "0.0", "0.3", "1.2", "99.1", "-1", "a.b", "0.", "", "1e9"])
        if name == "page_token":
            return rng.choice(self.tokens)
        if name == "spec_yaml":
            return mutate_text(rng, SPEC)
        if name in ("constraints",):
            return rng.choice(["sink.result <= 1e6", "sink.result >= 9**9**9 m", "probe.area < 1 m**9**9**9",
                               "probe.flag == true", "probe.area > 2", "x", "sink.result <= 1/0"])
        if name in ("text", "choice"):
            return rng.choice(TEXTS)
        if name == "media_type":
            return rng.choice(["text/plain", "model/gltf-binary", "", "x/y", "a" * 1000])
        if name == "name":
            return rng.choice(["", "fuzz", "g", "z" * 5000, LAUGHS])
        return rng.choice(["", "fuzz", "x" * 100, "\u00e9\u4e2d", "a" * 20_000, "%00\n\r", "probe.length"])


def mutate_text(rng: random.Random, text: str) -> str:
    """``text`` with one to three random edits: cut, duplicated or swapped lines, junk, bad numbers and units."""
    for _ in range(rng.randint(1, 3)):
        lines = text.split("\n")
        op = rng.randrange(8)
        i = rng.randrange(len(lines))
        if op == 0:
            del lines[i]
        elif op == 1:
            lines.insert(i, lines[rng.randrange(len(lines))])
        elif op == 2:
            k = rng.randrange(len(text) + 1)
            text = text[:k] + rng.choice(["[", "]", "{", ":", "- ", "&a ", "*a", "'", '"', "\t", "!!python/object:os.system ",
                                          "9**9**9", "1e999", "~", "\x00"]) + text[k:]
            continue
        elif op == 3:
            lines[i] = lines[i].replace(rng.choice(["0", "1", "5", "2", "10"]), rng.choice(
                ["1e23", "-1", "nan", "9" * 400, "1e12", "x", "[]", "{}", "0x"]), 1)
        elif op == 4:
            lines[i] = lines[i].replace(rng.choice(["m**2", "mm", "m", "s"]), rng.choice(UNITS[:25]), 1)
        elif op == 5:
            lines.append(rng.choice([LAUGHS, "[" * 300 + "]" * 300, "a: &x [1, *x]",
                                     "max_resamples: 1000000000000", "name: *l8", "x" * 1000]))
        elif op == 6:
            k = rng.randrange(len(text) + 1)
            text = text[:k] + text[k + rng.randint(1, 40):]
            continue
        else:
            lines[i], lines[-1] = lines[-1], lines[i]
        text = "\n".join(lines)
    return text


# -- random messages by reflection ------------------------------------------------------------------------------------

_INT_RANGES = {
    D.FieldDescriptor.TYPE_INT32: (-2 ** 31, 2 ** 31 - 1), D.FieldDescriptor.TYPE_SINT32: (-2 ** 31, 2 ** 31 - 1),
    D.FieldDescriptor.TYPE_INT64: (-2 ** 63, 2 ** 63 - 1), D.FieldDescriptor.TYPE_SINT64: (-2 ** 63, 2 ** 63 - 1),
    D.FieldDescriptor.TYPE_UINT32: (0, 2 ** 32 - 1), D.FieldDescriptor.TYPE_UINT64: (0, 2 ** 64 - 1),
    D.FieldDescriptor.TYPE_FIXED32: (0, 2 ** 32 - 1), D.FieldDescriptor.TYPE_FIXED64: (0, 2 ** 64 - 1),
    D.FieldDescriptor.TYPE_SFIXED32: (-2 ** 31, 2 ** 31 - 1), D.FieldDescriptor.TYPE_SFIXED64: (-2 ** 63, 2 ** 63 - 1),
}


def scalar(rng: random.Random, f: D.FieldDescriptor, pools: Pools) -> Any:
    t = f.type
    if t in (D.FieldDescriptor.TYPE_DOUBLE, D.FieldDescriptor.TYPE_FLOAT):
        value = rng.choice(REALS) if rng.random() < 0.7 else rng.uniform(-20, 20)
        return value if t == D.FieldDescriptor.TYPE_DOUBLE or abs(value) < 3e38 or value != value else 1.0
    if t in _INT_RANGES:
        lo, hi = _INT_RANGES[t]
        value = rng.choice(INTS) if rng.random() < 0.8 else rng.randint(lo, hi)
        return min(max(value, lo), hi)
    if t == D.FieldDescriptor.TYPE_BOOL:
        return rng.random() < 0.5
    if t == D.FieldDescriptor.TYPE_ENUM:
        numbers = [v.number for v in f.enum_type.values]
        return rng.choice(numbers + [99, -1])
    if t == D.FieldDescriptor.TYPE_BYTES:
        return rng.choice([b"", b"abc", os.urandom(rng.randint(0, 64)), b"\x00" * 100_000])
    return pools.string(rng, f.name)


def fill(msg: Message, rng: random.Random, pools: Pools, depth: int = 0) -> Message:
    """Random content in ``msg``: each field set or not, lists of 0 to 150 entries, unknown enum values."""
    chosen_oneofs = {o.name: rng.choice(o.fields).name for o in msg.DESCRIPTOR.oneofs if o.fields}
    for f in msg.DESCRIPTOR.fields:
        if f.containing_oneof is not None and not f.containing_oneof.name.startswith("_"):
            if chosen_oneofs.get(f.containing_oneof.name) != f.name or rng.random() < 0.1:
                continue
        elif rng.random() < 0.45:
            continue
        repeated = f.is_repeated
        is_map = f.message_type is not None and f.message_type.GetOptions().map_entry
        count = (rng.choice([0, 1, 1, 2, 3, 5]) if rng.random() < 0.95 else rng.choice([30, 150])) if repeated else 1
        if depth > 3 and f.message_type is not None:
            continue
        for _ in range(count):
            if is_map:
                key_f, value_f = f.message_type.fields_by_name["key"], f.message_type.fields_by_name["value"]
                key = scalar(rng, key_f, pools) if key_f.type != D.FieldDescriptor.TYPE_STRING else rng.choice(PATHS)
                container = getattr(msg, f.name)
                if value_f.message_type is not None:
                    fill(container[key], rng, pools, depth + 1)
                else:
                    container[key] = scalar(rng, value_f, pools)
            elif f.message_type is not None:
                target = getattr(msg, f.name).add() if repeated else getattr(msg, f.name)
                fill(target, rng, pools, depth + 1)
                if not repeated:
                    target.SetInParent()
            elif repeated:
                getattr(msg, f.name).append(scalar(rng, f, pools))
            else:
                setattr(msg, f.name, scalar(rng, f, pools))
    return msg


# -- valid requests, then mutated ---------------------------------------------------------------------------------------

def value_for(rng: random.Random, path: str) -> tuple[parameter_pb2.Value, str]:
    """A value (and unit) a free input takes, mostly; sometimes of a near miss."""
    v = parameter_pb2.Value
    pick = {
        "probe.length": lambda: (v(real=rng.uniform(0, 1000)), rng.choice(["", "mm", "cm", "m", "in"])),
        "probe.count": lambda: (v(integer=rng.randint(1, 100)), ""),
        "probe.flag": lambda: (v(boolean=rng.random() < 0.5), ""),
        "probe.label": lambda: (v(text=rng.choice(["a", "door", "é"])), ""),
        "probe.mode": lambda: (v(choice=rng.choice("abc")), ""),
        "probe.points": lambda: (v(array=parameter_pb2.RealArray(
            shape=[3, 2], data=[rng.uniform(-10, 10) for _ in range(6)])), rng.choice(["", "m", "mm"])),
        "probe.curve": lambda: (v(array=parameter_pb2.RealArray(
            shape=[n := rng.randint(0, 8)], data=[rng.uniform(-5, 5) for _ in range(n)])), ""),
        "probe.note": lambda: (v(blob=parameter_pb2.Blob(media_type="text/plain", data=os.urandom(8))), ""),
        "sink.gain": lambda: (v(real=rng.uniform(-100, 100)), ""),
    }
    return pick[path]() if path in pick else (v(real=1.0), "")


def bad_array(rng: random.Random) -> parameter_pb2.Value:
    shape, data = rng.choice([([3], [1.0, 2.0]), ([2 ** 31, 2 ** 31], [1.0]), ([0], [1.0]), ([3, 2], []),
                              ([2 ** 32 - 1] * 3, []), ([], [1.0, 2.0]), ([3, 2], [float("nan")] * 6),
                              ([1] * 40, [1.0]), ([6], [1.0] * 6), ([3, 2], [1e308] * 6)])
    return parameter_pb2.Value(array=parameter_pb2.RealArray(shape=shape, data=data))


def mutate(rng: random.Random, msg: Message, pools: Pools) -> Message:
    """``msg`` with one or two fields replaced by random content."""
    for _ in range(rng.randint(1, 2)):
        f = rng.choice(msg.DESCRIPTOR.fields)
        msg.ClearField(f.name)
        scratch = fill(type(msg)(), rng, pools)
        for other in scratch.DESCRIPTOR.fields:
            if other.name != f.name:
                scratch.ClearField(other.name)
        msg.MergeFrom(scratch)
    return msg


@dataclass
class Target:
    """One RPC: its stub method, request type, kind, how to make a valid request, and what it may change."""

    service: str
    name: str
    method: Callable
    request: type
    streaming: bool = False
    valid: Callable[[random.Random, Pools], Message] | None = None
    changes: bool = False
    weight: float = 1.0


def change_set(rng: random.Random, *, dry_run: bool | None = None) -> solver_pb2.PropagateRequest:
    req = solver_pb2.PropagateRequest(dry_run=rng.random() < 0.5 if dry_run is None else dry_run,
                                      author="fuzz", event_view=rng.choice([0, 1, 2]))
    for path in rng.sample(FREE, rng.randint(1, 3)):
        value, unit = value_for(rng, path)
        req.changes.add(path=path, value=value, unit=unit)
    if rng.random() < 0.3:  # a near miss: an entry of the wrong kind, unit, shape or bounds
        c = rng.choice(req.changes)
        which = rng.randrange(4)
        if which == 0:
            c.value.CopyFrom(bad_array(rng))
        elif which == 1:
            c.unit = rng.choice(UNITS)
        elif which == 2:
            c.value.CopyFrom(parameter_pb2.Value(text=rng.choice(TEXTS)))
        else:
            c.value.CopyFrom(parameter_pb2.Value(real=rng.choice(REALS)))
    if rng.random() < 0.05:  # many bad entries: the error's details must stay small
        for k in range(rng.choice([30, 150])):
            req.changes.add(path=f"nope.p{k}", value=parameter_pb2.Value(real=1.0))
    return req


def targets(solver: grpc.Channel, model: grpc.Channel, evo: grpc.Channel) -> list[Target]:
    s, m, e = (solver_pb2_grpc.SolverServiceStub(solver), model_pb2_grpc.ModelServiceStub(model),
               evolution_pb2_grpc.EvolutionServiceStub(evo))
    sp, mp = solver_pb2, model_pb2

    def session(pools: Pools, rng: random.Random) -> str:
        return rng.choice(pools.sessions)

    def evaluate(rng: random.Random, pools: Pools) -> Message:
        req = mp.EvaluateModelRequest()
        for path in FREE[:8]:
            value, _ = value_for(rng, path)
            req.inputs[path.split(".")[1]].CopyFrom(value)
        if rng.random() < 0.3:
            req.inputs[rng.choice(["points", "curve", "length"])].CopyFrom(bad_array(rng))
        return req

    return [
        Target("solver", "DescribeProject", s.DescribeProject, sp.DescribeProjectRequest, weight=0.3),
        Target("solver", "GetValues", s.GetValues, sp.GetValuesRequest,
               valid=lambda r, p: sp.GetValuesRequest(paths=r.sample(PATHS[:14], 3))),
        Target("solver", "Propagate", s.Propagate, sp.PropagateRequest, streaming=True,
               valid=lambda r, p: change_set(r), changes=True, weight=4),
        Target("solver", "WatchRevisions", s.WatchRevisions, sp.WatchRevisionsRequest, streaming=True, weight=0.15),
        Target("solver", "ListRevisions", s.ListRevisions, sp.ListRevisionsRequest,
               valid=lambda r, p: sp.ListRevisionsRequest(page_size=r.randint(0, 5))),
        Target("solver", "DiffRevisions", s.DiffRevisions, sp.DiffRevisionsRequest,
               valid=lambda r, p: sp.DiffRevisionsRequest(from_revision=r.randint(0, 3), to_revision=r.randint(0, 3))),
        Target("solver", "RevertRevision", s.RevertRevision, sp.RevertRevisionRequest, changes=True,
               valid=lambda r, p: sp.RevertRevisionRequest(revision=r.randint(0, 5))),
        Target("solver", "ResolveProject", s.ResolveProject, sp.ResolveProjectRequest, changes=True, weight=0.5),
        Target("model", "DescribeModel", m.DescribeModel, mp.DescribeModelRequest, weight=0.3),
        Target("model", "EvaluateModel", m.EvaluateModel, mp.EvaluateModelRequest, valid=evaluate, weight=2),
        Target("evolution", "StartSession", e.StartSession, epb.StartSessionRequest, changes=True, weight=2,
               valid=lambda r, p: epb.StartSessionRequest(spec_yaml=SPEC, seed=r.randint(0, 9), author="fuzz",
                                                          check_verdicts=r.random() < 0.2)),
        Target("evolution", "GetSession", e.GetSession, epb.GetSessionRequest,
               valid=lambda r, p: epb.GetSessionRequest(session_id=session(p, r))),
        Target("evolution", "ListSessions", e.ListSessions, epb.ListSessionsRequest, weight=0.5),
        Target("evolution", "MutateGeneration", e.MutateGeneration, epb.MutateGenerationRequest, changes=True,
               valid=lambda r, p: epb.MutateGenerationRequest(session_id=session(p, r), rate=r.uniform(0, 2))),
        Target("evolution", "SteerGeneration", e.SteerGeneration, epb.SteerGenerationRequest, changes=True,
               valid=lambda r, p: epb.SteerGenerationRequest(session_id=session(p, r), ranks=[
                   epb.Rank(number=r.randint(1, 8), weight=r.uniform(-1, 1)) for _ in range(r.randint(1, 3))])),
        Target("evolution", "SelectVariant", e.SelectVariant, epb.SelectVariantRequest, changes=True,
               valid=lambda r, p: epb.SelectVariantRequest(session_id=session(p, r), variant=str(r.randint(0, 8)))),
        Target("evolution", "MateVariants", e.MateVariants, epb.MateVariantsRequest, changes=True,
               valid=lambda r, p: epb.MateVariantsRequest(session_id=session(p, r), parents=["1", "2"],
                                                          mode=r.choice([0, 1, 2, 99]), weights=[0.5, 0.5])),
        Target("evolution", "UndoGeneration", e.UndoGeneration, epb.UndoGenerationRequest, changes=True,
               valid=lambda r, p: epb.UndoGenerationRequest(session_id=session(p, r))),
        Target("evolution", "GetGeneration", e.GetGeneration, epb.GetGenerationRequest,
               valid=lambda r, p: epb.GetGenerationRequest(session_id=session(p, r), generation=r.randint(0, 3))),
        Target("evolution", "ExpressVariants", e.ExpressVariants, epb.ExpressVariantsRequest,
               valid=lambda r, p: epb.ExpressVariantsRequest(session_id=session(p, r))),
        Target("evolution", "CheckVariants", e.CheckVariants, epb.CheckVariantsRequest, changes=True, weight=0.5,
               valid=lambda r, p: epb.CheckVariantsRequest(session_id=session(p, r))),
        Target("evolution", "CommitVariant", e.CommitVariant, epb.CommitVariantRequest, changes=True, weight=0.5,
               valid=lambda r, p: epb.CommitVariantRequest(session_id=session(p, r), variant=str(r.randint(0, 9)))),
        Target("evolution", "ListLineage", e.ListLineage, epb.ListLineageRequest,
               valid=lambda r, p: epb.ListLineageRequest(session_id=session(p, r), page_size=r.randint(0, 3))),
        Target("evolution", "ListOperations", e.ListOperations, epb.ListOperationsRequest,
               valid=lambda r, p: epb.ListOperationsRequest(session_id=session(p, r), page_size=r.randint(0, 3))),
        Target("evolution", "RenderContactSheet", e.RenderContactSheet, epb.RenderContactSheetRequest, weight=0.3,
               valid=lambda r, p: epb.RenderContactSheetRequest(session_id=session(p, r))),
        Target("evolution", "RenderLineage", e.RenderLineage, epb.RenderLineageRequest, weight=0.1,
               valid=lambda r, p: epb.RenderLineageRequest(session_id=session(p, r))),
        Target("evolution", "LockGenes", e.LockGenes, epb.LockGenesRequest, changes=True, weight=0.3,
               valid=lambda r, p: epb.LockGenesRequest(session_id=session(p, r), lock=r.sample(
                   ["g", "sink.gain", "probe.length", "nothing"], r.randint(0, 2)), unlock=r.sample(["g", "sink.gain"],
                                                                                                     r.randint(0, 1)))),
        Target("evolution", "ExportVariant", e.ExportVariant, epb.ExportVariantRequest, weight=0.2,
               valid=lambda r, p: epb.ExportVariantRequest(session_id=session(p, r), variant=str(r.randint(0, 8)),
                                                           format=r.choice([0, 1, 2, 3, 9]), scale=r.uniform(0, 1),
                                                           printable=r.random() < 0.5, resolution=r.randint(4, 40))),
    ]


# -- the run ------------------------------------------------------------------------------------------------------------

class Evolution:
    """``python -m loom.services.evolution`` against the fuzz project's solver."""

    def __init__(self, solver: str, tmp: Path) -> None:
        self.process = supervisor.start("the evolution service", [
            sys.executable, "-m", "loom.services.evolution", "--solver", solver, "--state-dir", str(tmp / "evo")],
            port_file=tmp / "evolution.port", log=tmp / "evolution.log")
        self.address = f"127.0.0.1:{self.process.wait_serving(60)}"
        client = EvolutionClient(self.address)
        client.wait_ready()
        client.close()


@pytest.fixture
def evolution(tmp_path):  # noqa: ANN001, ANN201
    started: list[Evolution] = []

    def start(solver: str) -> Evolution:
        started.append(Evolution(solver, tmp_path))
        return started[-1]

    yield start
    for service in started:
        assert service.process.stop(30) == 0


def call(target: Target, request: Message) -> tuple[grpc.StatusCode, grpc.RpcError | None, Any]:
    timeout = WATCH if target.name == "WatchRevisions" else DEADLINE
    try:
        reply = list(target.method(request, timeout=timeout)) if target.streaming else \
            target.method(request, timeout=timeout)
        return C.OK, None, reply
    except grpc.RpcError as exc:
        return exc.code(), exc, None


class Tail:
    """The length of an append-only list, read on from where the last read ended.

    A page token names the same place in every later read, so the walk keeps the token of the last item it saw and
    asks for one item from there: a read costs one call, plus one for each item added since.  (Reading each whole
    list at every check made the checks grow with the logs, the fuzzer quadratic in its requests.)
    """

    def __init__(self, method: Any, request: Callable[..., Message], items: str) -> None:
        self.method, self.request, self.items = method, request, items
        self.token, self.before = "", 0  # the token of item ``before`` ("" for item 0)

    def ask(self) -> grpc.Future:
        return self.method.future(self.request(page_size=1, page_token=self.token), timeout=DEADLINE)

    def length(self, asked: grpc.Future) -> int:
        while (reply := asked.result()).next_page_token:
            self.token, self.before = reply.next_page_token, self.before + 1
            asked = self.ask()
        return self.before + len(getattr(reply, self.items))


class State:
    """What a refused request must leave alone: the solver's head and values; how many sessions there are, the
    head and generations of each the fuzzer names (the first ones started, ``pools.sessions``; no request names
    another) and the length of their logs."""

    def __init__(self, solver: grpc.Channel, evo: grpc.Channel, pools: Pools) -> None:
        self.solver = solver_pb2_grpc.SolverServiceStub(solver)
        self.evo = evolution_pb2_grpc.EvolutionServiceStub(evo)
        self.pools = pools
        self.sessions = Tail(self.evo.ListSessions, epb.ListSessionsRequest, "sessions")
        self.logs: dict[str, Tail] = {}

    def now(self, evolution: bool = True) -> tuple[bytes, tuple | None]:
        """The solver's state, and the sessions' if asked: the questions asked at once (a round trip is most of
        each one's cost, and the services answer side by side)."""
        values = self.solver.GetValues.future(solver_pb2.GetValuesRequest(), timeout=DEADLINE)
        if not evolution:
            return values.result().SerializeToString(deterministic=True), None
        pool = self.pools.sessions
        for sid in pool:
            if sid not in self.logs:
                self.logs[sid] = Tail(self.evo.ListOperations,
                                      functools.partial(epb.ListOperationsRequest, session_id=sid), "operations")
        named = self.evo.ListSessions.future(epb.ListSessionsRequest(page_size=len(pool)), timeout=DEADLINE)
        count, logs = self.sessions.ask(), [self.logs[sid].ask() for sid in pool]
        return values.result().SerializeToString(deterministic=True), (
            (self.sessions.length(count), tuple((s.session_id, s.head_generation, s.generation_count)
                                                for s in named.result().sessions)),  # oldest first: the pool
            tuple(self.logs[sid].length(asked) for sid, asked in zip(pool, logs, strict=True)))


# Each request has its DEADLINE; the whole run is ten thousand of them (about three minutes on two cores), so its
# bound is the run's own, scaled with LOOM_FUZZ_REQUESTS, not pytest's 300 s for one test.
@pytest.mark.timeout(max(300, REQUESTS * 0.06))
def test_no_request_crashes_hangs_answers_unknown_or_changes_state_when_refused(up, evolution, tmp_path):
    run = up(PROJECT)
    service = evolution(run.solver)
    channels = [grpc.insecure_channel(a) for a in (run.solver, run.address("probe"), service.address)]
    pools = Pools()
    ts = targets(*channels)
    state = State(channels[0], channels[2], pools)
    evo = epb.StartSessionResponse
    for seed in (1, 2):
        reply = evolution_pb2_grpc.EvolutionServiceStub(channels[2]).StartSession(
            epb.StartSessionRequest(spec_yaml=SPEC, seed=seed, author="fuzz"), timeout=10)
        assert isinstance(reply, evo)
        pools.sessions.append(reply.session.session_id)
    # The first drawing imports matplotlib (a second or more on a busy machine): once, before the clock runs.
    evolution_pb2_grpc.EvolutionServiceStub(channels[2]).RenderLineage(
        epb.RenderLineageRequest(session_id=pools.sessions[0]), timeout=60)
    rng = random.Random(SEED)
    weights = [t.weight for t in ts]
    codes: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    slowest: dict[str, float] = collections.defaultdict(float)
    spent: dict[str, float] = collections.defaultdict(float)
    failures: list[str] = []
    solver_before, evo_before = state.now()
    started = time.monotonic()
    for i in range(REQUESTS):
        target = rng.choices(ts, weights)[0]
        if target.valid is not None and rng.random() < 0.6:
            request = target.valid(rng, pools)
            if rng.random() < 0.4:
                request = mutate(rng, request, pools)
        else:
            request = fill(target.request(), rng, pools)
        t0 = time.monotonic()
        code, error, reply = call(target, request)
        elapsed = time.monotonic() - t0
        key = f"{target.service}.{target.name}"
        codes[key][code.name] += 1
        slowest[key] = max(slowest[key], elapsed)
        spent[key] += elapsed
        where = f"#{i} {key}({str(request)[:300]!r})"
        if code == C.DEADLINE_EXCEEDED and target.name == "WatchRevisions":
            pass
        elif code not in ALLOWED:
            failures.append(f"{where}: {code.name} {error.details()[:300] if error else ''}")
        elif elapsed > DEADLINE:
            failures.append(f"{where}: answered after {elapsed:.2f} s")
        if error is not None and code in ALLOWED and error_info(error) is None:
            failures.append(f"{where}: {code.name} without an ErrorInfo: {error.details()[:200]}")
        if code == C.OK and target.name == "StartSession" and len(pools.sessions) < 6:
            pools.sessions.append(reply.session.session_id)
        if code == C.OK and target.name in ("ListSessions", "ListRevisions", "ListLineage", "ListOperations") \
                and reply.next_page_token and len(pools.tokens) < 40:
            pools.tokens.append(reply.next_page_token)
        if not target.changes and target.service != "model":
            continue
        t0 = time.monotonic()
        solver_now, evo_now = state.now(evolution=target.service == "evolution")
        if code != C.OK and solver_now != solver_before:
            failures.append(f"{where}: refused with {code.name}, but the solver's state changed")
        solver_before = solver_now
        if evo_now is not None:
            if code != C.OK and (evo_now[0] != evo_before[0] or evo_now[1][:len(evo_before[1])] != evo_before[1]):
                failures.append(f"{where}: refused with {code.name}, but the sessions changed")
            evo_before = evo_now
        spent["(the state checks)"] += time.monotonic() - t0
    seconds = time.monotonic() - started
    # The walks' lengths against the whole lists, read at once.
    stub = evolution_pb2_grpc.EvolutionServiceStub(channels[2])
    everything = stub.ListSessions(epb.ListSessionsRequest(page_size=1000), timeout=DEADLINE)
    logs = [stub.ListOperations(epb.ListOperationsRequest(session_id=sid, page_size=1000), timeout=DEADLINE)
            for sid in pools.sessions]
    assert not everything.next_page_token and not any(log.next_page_token for log in logs)
    assert state.now()[1] == ((len(everything.sessions), tuple(
        (s.session_id, s.head_generation, s.generation_count) for s in everything.sessions[:len(pools.sessions)])),
        tuple(len(log.operations) for log in logs))
    for channel in channels:
        channel.close()
    print(f"\n{REQUESTS} requests in {seconds:.1f} s ({REQUESTS / seconds:.0f} per second), seed {SEED}")
    names = sorted({c for counter in codes.values() for c in counter})
    print(f"{'RPC':40} {'requests':>8} " + " ".join(f"{n:>19}" for n in names) + "   slowest    in all")
    for key in sorted(codes):
        print(f"{key:40} {sum(codes[key].values()):8} " + " ".join(f"{codes[key][n]:19}" for n in names)
              + f"   {slowest[key]:.3f} s {spent[key]:7.1f} s")
    print(f"{'(the state checks)':40} {'':8} " + " ".join(f"{'':19}" for _ in names)
          + f"   {'':7} {spent['(the state checks)']:7.1f} s")
    assert {t.name for t in ts} == {k.split(".", 1)[1] for k in codes}, "an RPC was never fuzzed"
    assert not failures, f"{len(failures)} failures:\n" + "\n".join(failures[:30])


# -- files and the CLI --------------------------------------------------------------------------------------------------

def timed(fn: Callable[[], Any]) -> tuple[float, BaseException | None]:
    t0 = time.monotonic()
    try:
        fn()
    except BaseException as exc:  # noqa: BLE001 - judged by the caller
        return time.monotonic() - t0, exc
    return time.monotonic() - t0, None


def test_mutated_project_files_scenarios_and_gene_specs_fail_only_with_loom_errors(tmp_path):
    from .fuzzmodels import Probe, Sink

    interfaces = {"probe": Probe().interface, "sink": Sink().interface}
    sources = {"project": [PROJECT.read_text(), (EXAMPLES / "pump" / "project.yaml").read_text()],
               "scenario": [(PROJECTS.parent / "scenarios" / "pump_ok.yaml").read_text()],
               "spec": [SPEC]}
    rng = random.Random(SEED)
    counts: collections.Counter = collections.Counter()
    failures: list[str] = []
    file = tmp_path / "fuzzed.yaml"
    for i in range(FILE_CASES):
        kind = rng.choice(list(sources))
        text = mutate_text(rng, rng.choice(sources[kind]))
        file.write_text(text, encoding="utf-8", errors="surrogatepass")

        def load() -> None:
            if kind == "project":
                project = load_project(file)
                if project.name == "fuzz":
                    bind(project, interfaces)
            elif kind == "scenario":
                load_scenario(file)
            else:
                load_spec("fuzzed.yaml", text=text)

        elapsed, exc = timed(load)
        counts[(kind, type(exc).__name__ if exc else "ok")] += 1
        allowed = (ProjectError, LoomError) if kind != "spec" else (ValidationError,)
        if exc is not None and not isinstance(exc, allowed):
            failures.append(f"#{i} {kind}: {type(exc).__name__}: {str(exc)[:200]}\n{text[:400]}")
        elif elapsed > DEADLINE:
            failures.append(f"#{i} {kind}: took {elapsed:.2f} s\n{text[:400]}")
    print(f"\n{FILE_CASES} mutated files, seed {SEED}")
    for (kind, outcome), n in sorted(counts.items()):
        print(f"{kind:10} {outcome:20} {n:6}")
    assert not failures, f"{len(failures)} failures:\n" + "\n".join(failures[:20])


def test_fuzzed_cli_calls_end_with_one_line_and_change_nothing(up):
    run = up(PROJECT)
    rng = random.Random(SEED)
    before = run.client.head()
    refused = [["set", f"probe.length={rng.choice(['9**9**9 m', '3 mmm', '1e400 m', 'nan', '2000 mm'])}"],
               ["set", "probe.length=4 m**9**9**9"], ["set", f"probe.points={rng.choice(['[1,2]', '[[1e400]]', 'x'])}"],
               ["get", rng.choice(["nope.x", "probe.", "p" * 5000])], ["describe", rng.choice(["nope", "x" * 300])],
               ["diff", "0", str(2 ** 70)], ["revert", "-5"], ["set", "sink.area_cm=1"],
               ["set", *(f"nope.p{k}=1" for k in range(150))], ["set", "probe.mode=zz", "--dry-run"],
               ["set", "probe.count=1e23"], ["set", f"probe.length=1 {'m' * 60_000}"]]
    failures = []
    for args in refused[:CLI_CASES]:
        proc = subprocess.run([sys.executable, "-m", "loom", *args], capture_output=True, text=True,
                              env=cli_env(run.run_dir), timeout=60, cwd=run.run_dir.parent)
        lines = proc.stderr.strip().splitlines()
        if proc.returncode not in (1, 2) or "Traceback" in proc.stderr or len(lines) > 3 or \
                len(proc.stderr) > 4000:
            failures.append(f"loom {' '.join(args)[:100]}: exit {proc.returncode}\n{proc.stderr[-600:]}")
        if run.client.head() != before:
            failures.append(f"loom {' '.join(args)[:100]}: the head moved")
    assert not failures, "\n".join(failures)


def test_the_measured_freezes_are_refused_at_once_by_name(up, evolution):
    """The requests that froze services before the limits: each refused within the deadline, naming the input."""
    run = up(PROJECT)
    service = evolution(run.solver)
    solver = solver_pb2_grpc.SolverServiceStub(grpc.insecure_channel(run.solver))
    evo = evolution_pb2_grpc.EvolutionServiceStub(grpc.insecure_channel(service.address))
    long_unit = "m" * 60_000
    cases = [
        (lambda: list(solver.Propagate(solver_pb2.PropagateRequest(changes=[solver_pb2.Change(
            path="probe.length", value=parameter_pb2.Value(real=1.0), unit="m**9**9**9")]), timeout=DEADLINE)),
         "probe.length: unit 'm**9**9**9': exponent 387420489 is larger than 64"),
        (lambda: list(solver.Propagate(solver_pb2.PropagateRequest(changes=[solver_pb2.Change(
            path="probe.length", value=parameter_pb2.Value(real=1.0), unit=long_unit)]), timeout=DEADLINE)),
         f"probe.length: unit {long_unit[:40]!r}... is 60000 characters long, more than 256"),
        (lambda: evo.StartSession(epb.StartSessionRequest(spec_yaml=SPEC.replace(
            '"sink.result <= 1e6"', '"sink.result >= 9**9**9 m"')), timeout=DEADLINE),
         "gene spec: constraint 'sink.result >= 9**9**9 m': quantity '9**9**9 m': exponent 387420489 is larger "
         "than 64"),
        (lambda: evo.StartSession(epb.StartSessionRequest(spec_yaml=LAUGHS + "name: *l8\n" + SPEC.split("\n", 1)[1]),
                                  timeout=DEADLINE),
         "gene spec: too large (line 5): the aliases stand for more than 10000 nodes (*l3 alone for 7381)"),
        (lambda: evo.StartSession(epb.StartSessionRequest(spec_yaml=SPEC.replace("max_resamples: 2",
                                                                                  "max_resamples: 1000000000000")),
                                  timeout=DEADLINE),
         "gene spec: max_resamples must be an integer from 0 to 100, got 1000000000000"),
    ]
    sessions = len(evo.ListSessions(epb.ListSessionsRequest(page_size=1000), timeout=DEADLINE).sessions)
    head = run.client.head()
    for send, message in cases:
        with pytest.raises(grpc.RpcError) as info:
            send()
        assert (info.value.code(), info.value.details()) == (C.INVALID_ARGUMENT, message)
    assert len(evo.ListSessions(epb.ListSessionsRequest(page_size=1000), timeout=DEADLINE).sessions) == sessions
    assert run.client.head() == head
