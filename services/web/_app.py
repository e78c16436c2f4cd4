"""The Starlette application of `loom web`: three pages, a JSON API over the Backend, live events by SSE.

Safety (docs/web.md):
- every write (POST) carries the page's CSRF token in ``X-Loom-CSRF`` (compared in constant time) and, when the
  browser sends one, an ``Origin`` that is this server's own; a JSON body (``application/json``) of at most
  :data:`MAX_BODY` bytes;
- the ``Host`` header must name this server (no DNS rebinding);
- nothing from a request reaches a shell or a file path: parameter paths are looked up in the project's
  interfaces, session ids and variants go to the evolution service as strings it checks, static files are
  served by Starlette's StaticFiles from fixed folders;
- a bad request is a JSON error naming the field: ``{"error": {"code", "reason", "message", "field"}}``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import hmac
import json
import re
import secrets
import threading
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from loom._exceptions import LoomError, ValidationError
from loom._status import code_of

from ..evolution.client import GLB, MODES
from . import _evolution as ev
from ._backend import Backend, FieldError, event_json, revision_json

HERE = Path(__file__).resolve().parent
STATIC = HERE / "static"
THREE = HERE / "node_modules" / "three"
#: The largest request body accepted, in bytes.
MAX_BODY = 64 * 1024
#: The most entries of a change set, ranks or parents a request may hold.
MAX_ITEMS = 256
#: Seconds between SSE comments that keep an idle stream open through proxies.
KEEPALIVE = 15.0
PAGES = {"/": "project.html", "/door": "door.html", "/evolution": "evolution.html"}
_STATUS = {"INVALID_ARGUMENT": 400, "NOT_FOUND": 404, "ABORTED": 409, "FAILED_PRECONDITION": 409,
           "ALREADY_EXISTS": 409, "UNAUTHENTICATED": 401, "PERMISSION_DENIED": 403, "UNAVAILABLE": 503,
           "DEADLINE_EXCEEDED": 504, "OUT_OF_RANGE": 400}
_SESSION_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_VARIANT = re.compile(r"^\d{1,6}(\.\d{1,6})?$")
#: The export formats the page may ask for, and the file suffix of each media type the service answers with.
EXPORT_FORMATS = ("step", "stl", "glb")
EXPORT_SUFFIXES = {"model/step": "step", "model/stl": "stl", "model/gltf-binary": "glb"}


def error_response(exc: LoomError, *, status: int | None = None) -> JSONResponse:
    code = "INVALID_ARGUMENT" if isinstance(exc, FieldError) else code_of(exc).name
    body = {"code": code, "reason": exc.reason, "message": exc.message,
            "field": exc.metadata.get("field", ""), "metadata": exc.metadata}
    return JSONResponse({"error": body}, status_code=status or _STATUS.get(code, 500))


def refuse(status: int, reason: str, message: str, field: str = "") -> JSONResponse:
    return JSONResponse({"error": {"code": "PERMISSION_DENIED" if status == 403 else "INVALID_ARGUMENT",
                                   "reason": reason, "message": message, "field": field, "metadata": {}}},
                        status_code=status)


# -- reading a request's fields -------------------------------------------------------------------------------------
def _int(value: Any, field: str, *, minimum: int = 0, maximum: int = 2**62) -> int:  # noqa: ANN401
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise FieldError(field, f"expected a whole number, got {json.dumps(value)[:40]}")
    try:
        n = int(value)
    except ValueError:
        raise FieldError(field, f"expected a whole number, got {str(value)[:40]!r}") from None
    if not minimum <= n <= maximum:
        raise FieldError(field, f"{n} is out of range [{minimum}, {maximum}]")
    return n


def _opt_int(value: Any, field: str, **kw: int) -> int | None:  # noqa: ANN401
    return None if value is None or value == "" else _int(value, field, **kw)


def _real(value: Any, field: str, *, minimum: float = 0.0, maximum: float = 1e6) -> float:  # noqa: ANN401
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FieldError(field, f"expected a number, got {json.dumps(value)[:40]}")
    if not minimum <= float(value) <= maximum:
        raise FieldError(field, f"{value} is out of range [{minimum:g}, {maximum:g}]")
    return float(value)


def _opt_real(value: Any, field: str, **kw: float) -> float | None:  # noqa: ANN401
    return None if value is None else _real(value, field, **kw)


def _text(value: Any, field: str, *, limit: int = 500) -> str:  # noqa: ANN401
    if value is None:
        return ""
    if not isinstance(value, str):
        raise FieldError(field, f"expected text, got {json.dumps(value)[:40]}")
    if len(value) > limit:
        raise FieldError(field, f"at most {limit} characters, got {len(value)}")
    return value


def _variant(value: Any, field: str) -> str:  # noqa: ANN401
    text = str(value) if isinstance(value, int) and not isinstance(value, bool) else value
    if not isinstance(text, str) or not _VARIANT.match(text):
        raise FieldError(field, f"expected a variant \"N\" or \"G.N\", got {json.dumps(value)[:40]}")
    return text


def _list(value: Any, field: str) -> list[Any]:  # noqa: ANN401
    if not isinstance(value, list):
        raise FieldError(field, f"expected a list, got {json.dumps(value)[:40]}")
    if len(value) > MAX_ITEMS:
        raise FieldError(field, f"at most {MAX_ITEMS} entries, got {len(value)}")
    return value


def _session(request: Request) -> str:
    sid = request.path_params["sid"]
    if not _SESSION_ID.match(sid):
        raise FieldError("session", f"{sid[:40]!r} is not a session id")
    return sid


def _query_revision(request: Request, name: str = "revision") -> int | None:
    return _opt_int(request.query_params.get(name), name)


class _Events:
    """Server-sent events to every open page: the solver's new revisions, and the events of the propagations the
    pages start.  Written from threads (gRPC streams), read on the event loop."""

    def __init__(self) -> None:
        self.loop: asyncio.AbstractEventLoop | None = None
        self.queues: set[asyncio.Queue[str]] = set()

    def publish(self, kind: str, data: dict[str, Any]) -> None:
        message = f"event: {kind}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        for q in list(self.queues):
            loop.call_soon_threadsafe(_offer, q, message)


def _offer(q: asyncio.Queue[str], message: str) -> None:
    with contextlib.suppress(asyncio.QueueFull):  # a page that reads nothing loses events, never the server memory
        q.put_nowait(message)


def create_app(backend: Backend, *, allowed_hosts: list[str], origins: list[str], csrf: str = "",
               watch: bool = True) -> Starlette:
    """The app for ``backend``. ``allowed_hosts``: the Host header values accepted; ``origins``: the Origin values
    a write may come from; ``csrf``: the token (a random one if empty); ``watch``: follow the solver's revisions."""
    token = csrf or secrets.token_urlsafe(32)
    events = _Events()
    stop = threading.Event()
    propagation_ids = iter(range(1, 2**62))
    id_lock = threading.Lock()

    def page(name: str) -> Callable:
        text = (STATIC / name).read_text(encoding="utf-8")
        # the one inline script is the import map (three.js's bare imports): allowed by its hash, nothing else
        inline = re.findall(r'<script type="importmap">(.*?)</script>', text, flags=re.S)
        hashes = " ".join(f"'sha256-{base64.b64encode(hashlib.sha256(t.encode()).digest()).decode()}'" for t in inline)
        policy = (f"default-src 'self'; script-src 'self' {hashes}; img-src 'self' data: blob:; "
                  "style-src 'self' 'unsafe-inline'; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; "
                  "form-action 'self'")

        async def handler(request: Request) -> Response:
            return HTMLResponse(text.replace("{{csrf}}", token),
                                headers={"Content-Security-Policy": policy, "X-Content-Type-Options": "nosniff",
                                         "Referrer-Policy": "no-referrer", "Cache-Control": "no-store"})
        return handler

    async def call(fn: Callable, *args: Any, **kw: Any) -> Any:  # noqa: ANN401
        return await run_in_threadpool(fn, *args, **kw)

    async def body(request: Request) -> dict[str, Any]:
        data = await request.body()
        if len(data) > MAX_BODY:
            raise FieldError("body", f"at most {MAX_BODY} bytes, got {len(data)}")
        try:
            parsed = json.loads(data or b"{}")
        except (ValueError, UnicodeDecodeError) as exc:
            raise FieldError("body", f"not JSON: {exc}") from None
        if not isinstance(parsed, dict):
            raise FieldError("body", "expected a JSON object")
        return parsed

    def guarded(handler: Callable) -> Callable:
        """A route whose LoomErrors become JSON errors; a POST one is checked for CSRF first."""

        async def run(request: Request) -> Response:
            if request.method == "POST":
                refused = _check_write(request)
                if refused is not None:
                    return refused
            try:
                return await handler(request)
            except LoomError as exc:
                return error_response(exc)
        return run

    def _check_write(request: Request) -> Response | None:
        origin = request.headers.get("origin")
        if origin is not None and origin not in origins:
            return refuse(403, "CROSS_ORIGIN", f"a write from {origin[:80]} is refused: only this page may write")
        given = request.headers.get("x-loom-csrf", "")
        if not hmac.compare_digest(given.encode(), token.encode()):
            return refuse(403, "CSRF", "a write needs the page's token in the X-Loom-CSRF header "
                                       "(reload the page)", "X-Loom-CSRF")
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return refuse(415, "CONTENT_TYPE", "a write's body is JSON (Content-Type: application/json)",
                          "Content-Type")
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > MAX_BODY:
            return refuse(413, "TOO_LARGE", f"a write's body is at most {MAX_BODY} bytes", "body")
        return None

    # -- the project ---------------------------------------------------------------------------------------------------
    async def project(request: Request) -> Response:
        return JSONResponse(await call(backend.project))

    async def values(request: Request) -> Response:
        return JSONResponse(await call(backend.values, _query_revision(request)))

    async def blob(request: Request) -> Response:
        path = _text(request.query_params.get("path"), "path", limit=200)
        if not path:
            raise FieldError("path", "give the blob's parameter, e.g. form.mesh_glb")
        value = await call(backend.blob, path, _query_revision(request))
        return Response(value.data, media_type=value.media_type,
                        headers={"Cache-Control": "no-store", "X-Loom-Sha256": value.sha256})

    async def log(request: Request) -> Response:
        limit = _int(request.query_params.get("limit", "50"), "limit", maximum=1000)
        return JSONResponse({"revisions": await call(backend.log, limit)})

    async def diff(request: Request) -> Response:
        a = _int(request.query_params.get("from"), "from") if "from" in request.query_params else None
        if a is None:
            raise FieldError("from", "give the revision to compare from (0: the defaults)")
        b = _opt_int(request.query_params.get("to"), "to")
        return JSONResponse({"from": a, "to": b, "changes": await call(backend.diff, a, b)})

    async def propagate(request: Request) -> Response:
        data = await body(request)
        changes = data.get("changes")
        if not isinstance(changes, dict) or not changes:
            raise FieldError("changes", "give at least one {\"model.parameter\": value}, e.g. "
                                        "{\"form.b_pillar_scale\": \"1.4\"}")
        if len(changes) > MAX_ITEMS:
            raise FieldError("changes", f"at most {MAX_ITEMS} entries, got {len(changes)}")
        info = await call(backend.solver.describe)
        parsed: dict[str, Any] = {}
        for path, value in changes.items():
            spec = info.find(path) if isinstance(path, str) and path.count(".") == 1 else None
            if spec is None:
                raise FieldError(f"changes.{str(path)[:80]}", "no such parameter in the project")
            if path not in info.free_inputs:
                raise FieldError(f"changes.{path}", "not a free input (an output, or driven by a connection)")
            if isinstance(value, bool | int | float):
                parsed[path] = value
            elif isinstance(value, str) and 0 < len(value) <= 200:
                parsed[path] = value.strip()
            elif isinstance(value, list) and len(value) <= 100_000:
                import numpy as np

                try:
                    parsed[path] = np.array(value, dtype=float)
                except (TypeError, ValueError):
                    raise FieldError(f"changes.{path}", "an array of numbers is expected") from None
            else:
                raise FieldError(f"changes.{path}", "expected a number, truth value, text such as \"4.5 mm\", or an "
                                                    "array of numbers")
        dry_run = data.get("dry_run", False)
        if not isinstance(dry_run, bool):
            raise FieldError("dry_run", "expected true or false")
        base = _opt_int(data.get("base_revision"), "base_revision")
        message = _text(data.get("message"), "message")
        with id_lock:
            pid = next(propagation_ids)
        events.publish("propagation", {"id": pid, "kind": "begin", "dry_run": dry_run, "paths": list(parsed)})

        def on_event(event: Any) -> None:  # noqa: ANN401
            events.publish("propagation", {"id": pid, "dry_run": dry_run, **event_json(event)})

        try:
            result = await call(backend.propagate, parsed, dry_run=dry_run, base_revision=base, message=message,
                                on_event=on_event)
        except LoomError as exc:
            events.publish("propagation", {"id": pid, "dry_run": dry_run, "kind": "failed", "message": exc.message,
                                           "reason": exc.reason, "model": exc.metadata.get("model", "")})
            raise
        return JSONResponse({"propagation": pid, **result})

    async def revert(request: Request) -> Response:
        data = await body(request)
        if "revision" not in data:
            raise FieldError("revision", "give the revision whose free inputs to restore")
        revision = _int(data.get("revision"), "revision")
        base = _opt_int(data.get("base_revision"), "base_revision")
        result = await call(backend.revert, revision, base)
        return JSONResponse({"revision": result})

    async def stream(request: Request) -> Response:
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=1000)
        events.loop = asyncio.get_running_loop()
        events.queues.add(q)

        async def gen() -> AsyncIterator[str]:
            try:
                yield "retry: 1000\n: loom web\n\n"
                while True:
                    try:
                        yield await asyncio.wait_for(q.get(), KEEPALIVE)
                    except TimeoutError:
                        yield ": keepalive\n\n"
            finally:
                events.queues.discard(q)
        return StreamingResponse(gen(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    # -- evolution -----------------------------------------------------------------------------------------------------
    async def evo_status(request: Request) -> Response:
        try:
            client = await call(backend.evolution)
            sessions = await call(client.sessions)
        except LoomError as exc:
            return JSONResponse({"available": False, "message": exc.message, "sessions": [],
                                 "genes": backend.genes_name})
        return JSONResponse({"available": True, "address": client.address, "genes": backend.genes_name,
                             "sessions": [{"id": s.session_id, "name": s.name, "seed": s.seed,
                                           "head_generation": s.head_generation,
                                           "generation_count": s.generation_count} for s in sessions]})

    async def evo_start(request: Request) -> Response:
        data = await body(request)
        if not backend.genes_yaml:
            raise FieldError("genes", "`loom web` was started without a genes file (--genes)")
        seed = _opt_int(data.get("seed"), "seed", maximum=2**63 - 1)
        rate = _opt_real(data.get("rate"), "rate", maximum=100.0)
        check = data.get("check", False)
        if not isinstance(check, bool):
            raise FieldError("check", "expected true or false")
        client = await call(backend.evolution)
        r = await call(client.start, backend.genes_yaml, spec_name=backend.genes_name, seed=seed, rate=rate,
                       check=check, author=backend.author)
        return JSONResponse({"session": ev.session_json(r.session), "generation": ev.generation_json(r.generation)})

    async def evo_session(request: Request) -> Response:
        sid = _session(request)
        client = await call(backend.evolution)
        r = await call(client.session, sid)
        return JSONResponse({"session": ev.session_json(r.session), "generation": ev.generation_json(r.generation)})

    async def evo_generation(request: Request) -> Response:
        sid = _session(request)
        g = _int(request.path_params["g"], "generation", maximum=10**6)
        client = await call(backend.evolution)
        return JSONResponse({"generation": ev.generation_json(await call(client.generation, sid, g))})

    async def evo_meshes(request: Request) -> Response:
        sid = _session(request)
        g = _int(request.path_params["g"], "generation", maximum=10**6)
        members = None
        if request.query_params.get("members"):
            members = {_int(m, "members", maximum=8) for m in request.query_params["members"].split(",")[:9]}
        client = await call(backend.evolution)
        r = await call(client.express, sid, g, artifacts=True, media_types=[GLB])
        return Response(ev.pack_meshes(r, members), media_type="application/octet-stream",
                        headers={"Cache-Control": "private, max-age=3600"})

    async def evo_lineage(request: Request) -> Response:
        sid = _session(request)
        client = await call(backend.evolution)

        def read() -> dict[str, Any]:
            head = client.session(sid).session.head_generation
            return {"head": head, "generations": [ev.generation_json(g) for g in client.iter_lineage(sid)]}
        return JSONResponse(await call(read))

    async def evo_operation(request: Request) -> Response:
        sid = _session(request)
        op = request.path_params["op"]
        data = await body(request)
        client = await call(backend.evolution)
        rate = _opt_real(data.get("rate"), "rate", maximum=100.0)
        if op == "mutate":
            g = await call(client.mutate, sid, rate=rate)
        elif op == "steer":
            marks = _list(data.get("ranks"), "ranks")
            if not marks:
                raise FieldError("ranks", "mark at least one variant (+, ++, −, −−)")
            ranks = []
            for i, item in enumerate(marks):
                if not isinstance(item, dict):
                    raise FieldError(f"ranks[{i}]", "expected {\"number\": N, \"mark\": \"+\"}")
                number = _int(item.get("number"), f"ranks[{i}].number", minimum=1, maximum=8)
                mark = item.get("mark")
                if mark not in ev.MARKS:
                    raise FieldError(f"ranks[{i}].mark", f"one of {', '.join(ev.MARKS)}, got {json.dumps(mark)[:20]}")
                ranks.append((number, ev.MARKS[mark]))
            g = await call(client.steer, sid, ranks, rate=rate)
        elif op == "select":
            g = await call(client.select, sid, _variant(data.get("variant"), "variant"), rate=rate)
        elif op == "mate":
            parents = [_variant(p, f"parents[{i}]") for i, p in enumerate(_list(data.get("parents"), "parents"))]
            if len(parents) < 2:
                raise FieldError("parents", f"mating needs two or more parents, got {len(parents)}")
            mode = data.get("mode", "random")
            if mode not in MODES:
                raise FieldError("mode", f"one of {', '.join(MODES)}, got {json.dumps(mode)[:20]}")
            weights = [_real(w, f"weights[{i}]", maximum=1000.0)
                       for i, w in enumerate(_list(data.get("weights", []), "weights"))]
            if weights and len(weights) != len(parents):
                raise FieldError("weights", f"one weight per parent: {len(parents)} parents, {len(weights)} weights")
            g = await call(client.mate, sid, parents, mode=mode, weights=weights)
        elif op == "undo":
            g = await call(client.undo, sid, _opt_int(data.get("generation"), "generation", maximum=10**6))
        elif op == "check":
            g = await call(client.check, sid, _opt_int(data.get("generation"), "generation", maximum=10**6))
        elif op == "commit":
            variant = _variant(data.get("variant"), "variant")
            r = await call(client.commit, sid, variant, author=backend.author,
                           message=_text(data.get("message"), "message"))
            return JSONResponse({"revision": r.revision, "variant": ev.variant_json(r.variant)})
        else:
            raise FieldError("operation", f"{op[:40]!r}: one of mutate, steer, select, mate, undo, check, commit")
        return JSONResponse({"generation": ev.generation_json(g)})

    async def evo_export(request: Request) -> Response:
        """The variant as a file to download: STEP (the exact surface, m), STL (mm) or GLB (m), optionally a
        printable solid at a scale; nothing committed.  The file's name is made from the variant id the service
        answers with (digits and one dot), never from the request."""
        from loom.models.form import parse_scale
        from loom.models.form._printable import check_scale

        sid = _session(request)
        data = await body(request)
        variant = _variant(data.get("variant"), "variant")
        fmt = data.get("format")
        if fmt not in EXPORT_FORMATS:
            raise FieldError("format", f"one of {', '.join(EXPORT_FORMATS)}, got {json.dumps(fmt)[:20]}")
        printable = data.get("printable", False)
        if not isinstance(printable, bool):
            raise FieldError("printable", f"expected true or false, got {json.dumps(printable)[:20]}")
        raw = data.get("scale")
        scale = None
        if isinstance(raw, bool) or not isinstance(raw, str | int | float | None):
            raise FieldError("scale", f"expected a scale such as \"1:10\", got {json.dumps(raw)[:20]}")
        try:
            if isinstance(raw, str) and raw.strip():
                scale = parse_scale(raw[:40])
            elif isinstance(raw, int | float):
                scale = check_scale(float(raw))
        except ValidationError as exc:
            raise FieldError("scale", "; ".join(exc.problems).removeprefix("scale: ")) from None
        if fmt == "step" and (printable or scale is not None):
            raise FieldError("printable" if printable else "scale",
                             "STEP is the exact surface as designed: a printable solid or a scale is for STL or GLB")
        thickness = _opt_real(data.get("thickness_mm"), "thickness_mm", minimum=0.01, maximum=1000.0)
        resolution = _opt_int(data.get("resolution"), "resolution", minimum=8, maximum=512)
        client = await call(backend.evolution)
        r = await call(client.export, sid, variant, format=fmt, printable=printable, scale=scale,
                       wall_thickness_mm=thickness, resolution=resolution)
        ext = EXPORT_SUFFIXES.get(r.file.media_type, "bin")
        vid = r.variant_id if _VARIANT.match(r.variant_id) else ""  # digits and a dot: safe in a header and a name
        return Response(bytes(r.file.data), media_type=r.file.media_type or "application/octet-stream",
                        headers={"Content-Disposition": f'attachment; filename="variant-{vid or "unknown"}.{ext}"',
                                 "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
                                 "X-Loom-Variant": vid, "X-Loom-Sha256": r.file.sha256})

    async def csrf_probe(request: Request) -> Response:
        return JSONResponse({"ok": True})

    # -- following the solver --------------------------------------------------------------------------------------
    def follow() -> None:
        """The solver's new revisions to every page; reconnects until the app stops."""
        while not stop.is_set():
            client = backend.solver.another()
            try:
                for r in client.watch():
                    events.publish("revision", revision_json(r))
                    if stop.is_set():
                        break
            except LoomError as exc:
                events.publish("solver", {"ok": False, "message": exc.message})
            finally:
                client.close()
            stop.wait(1.0)

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        events.loop = asyncio.get_running_loop()
        thread = None
        if watch:
            thread = threading.Thread(target=follow, name="loom-web-watch", daemon=True)
            thread.start()
        try:
            yield
        finally:
            stop.set()

    api = [
        Route("/api/project", guarded(project)),
        Route("/api/values", guarded(values)),
        Route("/api/blob", guarded(blob)),
        Route("/api/log", guarded(log)),
        Route("/api/diff", guarded(diff)),
        Route("/api/propagate", guarded(propagate), methods=["POST"]),
        Route("/api/revert", guarded(revert), methods=["POST"]),
        Route("/api/ping", guarded(csrf_probe), methods=["POST"]),
        Route("/api/events", stream),
        Route("/api/evolution", guarded(evo_status)),
        Route("/api/evolution/sessions", guarded(evo_start), methods=["POST"]),
        Route("/api/evolution/sessions/{sid}", guarded(evo_session)),
        Route("/api/evolution/sessions/{sid}/lineage", guarded(evo_lineage)),
        Route("/api/evolution/sessions/{sid}/generations/{g}", guarded(evo_generation)),
        Route("/api/evolution/sessions/{sid}/generations/{g}/meshes", guarded(evo_meshes)),
        Route("/api/evolution/sessions/{sid}/export", guarded(evo_export), methods=["POST"]),
        Route("/api/evolution/sessions/{sid}/{op}", guarded(evo_operation), methods=["POST"]),
    ]
    routes = [*(Route(path, page(name)) for path, name in PAGES.items()), *api,
              Mount("/static", StaticFiles(directory=STATIC), name="static")]
    if THREE.is_dir():
        routes += [Mount("/vendor/three/build", StaticFiles(directory=THREE / "build")),
                   Mount("/vendor/three/examples/jsm", StaticFiles(directory=THREE / "examples" / "jsm"))]
    app = Starlette(routes=routes, lifespan=lifespan,
                    middleware=[Middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)])
    app.state.csrf = token
    app.state.events = events
    return app
