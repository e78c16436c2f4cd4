"""``loom evolve``: interactive form synthesis against the running project.

    loom evolve serve                    start the evolution service in the background (.loom/evolution.json)
    loom evolve start GENES.yaml         a new session; prints generation 0
    loom evolve mutate | rank 3+ 5- | select 4 | mate 2 7 | undo [G]
    loom evolve check | commit 4 | sheet -o sheet.png | lineage | show | sessions
    loom evolve lock beltline_wedge | unlock beltline_wedge   keep genes or groups as they are
    loom evolve export 3.4 --format step|stl|glb -o FILE [--printable] [--scale 1:10]   a variant as a file
    loom evolve stop                     stop the background service
    loom evolve                          an interactive loop of the same commands

The service is found by ``--evolution`` / ``LOOM_EVOLUTION`` / the run file
``evolution.json`` in the run folder; the session by ``--session`` /
``LOOM_EVOLUTION_SESSION`` / the newest one.  Reading commands take ``--json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import sys
from pathlib import Path
from typing import Any

from loom._exceptions import LoomError
from loom.services import supervisor
from loom.services.supervisor import alive, terminate

RUN_FILE = "evolution.json"
#: Seconds `loom evolve serve` waits for the service to bind.
SERVE_TIMEOUT = 60.0
STOP_TIMEOUT = 15.0
#: A_i of the rank marks: 3+ 3++ 3- 3--, or 3=0.7.
RANK_WEIGHTS = {"+": 0.5, "++": 1.0, "-": -0.5, "--": -1.0}
_RANK = re.compile(r"^(\d+)(\+\+|\+|--|-|=(-?\d+(?:\.\d*)?(?:e-?\d+)?))$")
SHEET_FILE = "evolve-sheet.png"


# -- finding the service and the session ----------------------------------------------------------------------------
def _run_dir(args) -> Path:  # noqa: ANN001
    from ._up import run_dir

    return run_dir(args)


def _run_file(args) -> dict[str, Any] | None:  # noqa: ANN001
    try:
        return json.loads((_run_dir(args) / RUN_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def evolution_address(args, *, with_certificate: bool = True) -> str:  # noqa: ANN001
    """--evolution, else LOOM_EVOLUTION, else the run file `loom evolve serve` wrote (of a secured service: its
    token port, for a caller ``with_certificate`` False)."""

    if getattr(args, "evolution", ""):
        return args.evolution
    if os.environ.get("LOOM_EVOLUTION"):
        return os.environ["LOOM_EVOLUTION"]
    data = _run_file(args)
    if data is None or not alive(int(data.get("pid", 0))):
        raise LoomError(f"no evolution service is running in {_run_dir(args)}/ (start one with `loom evolve serve`, "
                        f"or pass --evolution host:port)")
    if data.get("token_address") and not with_certificate:
        return data["token_address"]
    return data["address"]


def _client(args):  # noqa: ANN001, ANN202
    from loom.services.evolution import EvolutionClient

    from ._up import credentials

    creds = credentials(args)
    return EvolutionClient(evolution_address(args, with_certificate=bool(creds and creds.cert)), credentials=creds)


def _session_id(args, client) -> str:  # noqa: ANN001
    if getattr(args, "session", ""):
        return args.session
    if os.environ.get("LOOM_EVOLUTION_SESSION"):
        return os.environ["LOOM_EVOLUTION_SESSION"]
    sessions = client.sessions()
    if not sessions:
        raise LoomError("no session yet: `loom evolve start GENES.yaml` first")
    return sessions[-1].session_id


# -- showing --------------------------------------------------------------------------------------------------------
def _verdict_values(verdict) -> dict[str, Any]:  # noqa: ANN001
    from loom.codec import from_proto

    return {p.path: from_proto(p.value) for p in verdict.values}


def variant_json(v) -> dict[str, Any]:  # noqa: ANN001
    out: dict[str, Any] = {"id": v.variant_id, "number": v.number, "operator": _operator(v.operator),
                           "parents": list(v.parents), "genes": list(v.genes), "resamples": v.resamples,
                           "committed_revision": _optional(v, "committed_revision"), "verdict": None}
    if v.HasField("verdict"):
        out["verdict"] = {"ok": v.verdict.ok, "error": v.verdict.error, "revision": _optional(v.verdict, "revision"),
                          "broken": list(v.verdict.broken_constraints), "values": _verdict_values(v.verdict)}
    return out


def _optional(msg, field: str) -> Any:  # noqa: ANN001
    """An optional field's value, None when unset."""
    return getattr(msg, field) if msg.HasField(field) else None


def generation_json(g) -> dict[str, Any]:  # noqa: ANN001
    return {"generation": g.number, "parent": _optional(g, "parent"), "operator": _operator(g.operator), "rate": g.rate,
            "direction_norm": float(sum(x * x for x in g.direction) ** 0.5),
            "members": [variant_json(v) for v in [g.origin, *g.variants]]}


def _operator(value: int) -> str:
    from loom.evolution.v1 import evolution_pb2 as epb

    return epb.Operator.Name(value).removeprefix("OPERATOR_").lower().replace("_", "-")


def _show_generation(g, *, title: str = "") -> None:  # noqa: ANN001
    from loom.values import describe
    from . import _show

    origin = list(g.origin.genes)
    verdict_paths: list[str] = []
    for v in [g.origin, *g.variants]:
        for p in v.verdict.values if v.HasField("verdict") else []:
            if p.path not in verdict_paths:
                verdict_paths.append(p.path)
    rows = []
    for v in [g.origin, *g.variants]:
        dist = sum((a - b) ** 2 for a, b in zip(v.genes, origin)) ** 0.5
        if v.HasField("verdict"):
            values = _verdict_values(v.verdict)
            state = "✓" if v.verdict.ok else ("✗ " + (v.verdict.error[:60] or "; ".join(v.verdict.broken_constraints)))
            cells = [describe(values[p]) if p in values else "" for p in verdict_paths]
        else:
            state, cells = "unchecked", ["" for _ in verdict_paths]
        rows.append([v.variant_id + (" (origin)" if v.number == 0 else ""), _operator(v.operator),
                     " ".join(v.parents), f"{dist:.4g}", state, *cells,
                     f"r{v.committed_revision}" if v.HasField("committed_revision") else ""])
    origin_of = f", from {g.parent}" if g.HasField("parent") else ""
    _show.table(title or f"generation {g.number} ({_operator(g.operator)}, rate {g.rate:g}{origin_of})",
                ["variant", "operator", "parents", "|Δ origin|", "verdict", *[p for p in verdict_paths], "committed"],
                rows)


def _emit(args, g, *, title: str = "") -> None:  # noqa: ANN001
    from . import _show

    if args.json:
        _show.print_json(generation_json(g))
    else:
        _show_generation(g, title=title)


# -- commands -------------------------------------------------------------------------------------------------------
def cmd_serve(args) -> int:  # noqa: ANN001
    from . import _show
    from ._up import read_run_file, solver_address

    directory = _run_dir(args)
    existing = _run_file(args)
    if existing and alive(int(existing.get("pid", 0))):
        raise LoomError(f"an evolution service is already running in {directory}/ at {existing['address']}")
    up = read_run_file(directory) or {}
    secured = bool(up.get("security"))
    # a secured project's evolution service calls the solver's mutual-TLS port, with a certificate of its own
    solver = up["solver"] if secured and not (args.solver or os.environ.get("LOOM_SOLVER")) else solver_address(args)
    state = Path(args.state_dir or directory / "evolution").resolve()
    directory.mkdir(parents=True, exist_ok=True)
    log_path = directory / "evolution.log"
    argv = [sys.executable, "-m", "loom.services.evolution", "--solver", solver, "--state-dir", str(state),
            "--host", args.host]
    if secured:
        from loom import pki

        folder = Path(up["security"]["dir"])
        files = pki.paths(folder, "evolution")
        if not files.cert.exists():
            pki.issue(folder, "evolution")
        argv += ["--project", up["project"], "--token-port", "0", "--health-port", "0", "--tls-cert", str(files.cert),
                 "--tls-key", str(files.key), "--tls-ca", str(files.ca), "--tokens", str(folder / "tokens.json")]
    port_file = directory / "evolution.port"
    process = supervisor.start("the evolution service", argv, port=args.port, port_file=port_file, log=log_path,
                               new_session=True)
    try:
        port = process.wait_serving(SERVE_TIMEOUT)
    except LoomError:
        process.stop()
        raise
    info = {"address": f"{args.host}:{port}", "pid": process.pid, "solver": solver,
            "state_dir": str(state), "log": str(log_path)}
    if secured:
        info["token_address"] = f"{args.host}:{supervisor.read_port(Path(f'{port_file}.token'))}"
        info["health_port"] = supervisor.read_port(Path(f"{port_file}.health")) or 0
    (directory / RUN_FILE).write_text(json.dumps(info, indent=2) + "\n")
    if args.json:
        _show.print_json(info)
    else:
        _show.console.print(f"evolution service at {info['address']} (pid {process.pid}) for the solver at {solver}; "
                            f"sessions in {state}")
    return 0


def cmd_stop(args) -> int:  # noqa: ANN001
    from . import _show

    data = _run_file(args)
    path = _run_dir(args) / RUN_FILE
    if data is None or not alive(int(data.get("pid", 0))):
        path.unlink(missing_ok=True)
        _show.console.print(f"no evolution service is running in {_run_dir(args)}/")
        return 0
    terminate(int(data["pid"]), STOP_TIMEOUT)
    path.unlink(missing_ok=True)
    _show.console.print(f"stopped the evolution service at {data['address']}")
    return 0


def cmd_start(args) -> int:  # noqa: ANN001
    from . import _show

    spec_path = Path(args.genes)
    try:
        text = spec_path.read_text()
    except OSError as exc:
        raise LoomError(f"{args.genes}: cannot read ({exc.strerror})") from exc
    seed_step = None
    if getattr(args, "seed_step", ""):  # issue 12, item 7: the bytes travel, never a path on the server
        try:
            seed_step = Path(args.seed_step).read_bytes()
        except OSError as exc:
            raise LoomError(f"{args.seed_step}: cannot read ({exc.strerror})") from exc
    with _client(args) as client:
        r = client.start(text, spec_name=spec_path.name, seed=args.seed, rate=args.rate, count=args.count,
                         check=args.check, author=args.author, seed_step=seed_step)
    args.session = r.session.session_id
    if args.json:
        _show.print_json({"session": r.session.session_id, "seed": r.session.seed,
                          "base_revision": r.session.base_revision, **generation_json(r.generation)})
        return 0
    _show.console.print(f"session {r.session.session_id} (seed {r.session.seed}) over {len(r.session.spec.genes)} "
                        f"genes from revision {r.session.base_revision}")
    _show_generation(r.generation)
    return 0


def cmd_sessions(args) -> int:  # noqa: ANN001
    from . import _show

    with _client(args) as client:
        sessions = client.sessions()
    rows = [{"session": s.session_id, "name": s.name, "seed": s.seed, "head": s.head_generation,
             "generations": s.generation_count, "created_at": s.create_time.ToDatetime().isoformat() + "Z"}
            for s in sessions]
    if args.json:
        _show.print_json(rows)
    else:
        _show.table("evolution sessions", ["session", "name", "seed", "head", "generations", "started (UTC)"],
                    [list(r.values()) for r in rows])
    return 0


def _with_session(args, call):  # noqa: ANN001, ANN202
    with _client(args) as client:
        return call(client, _session_id(args, client))


def cmd_show(args) -> int:  # noqa: ANN001
    _emit(args, _with_session(args, lambda c, s: c.generation(s, args.generation)))
    return 0


def cmd_mutate(args) -> int:  # noqa: ANN001
    _emit(args, _with_session(args, lambda c, s: c.mutate(s, rate=args.rate, count=args.count)))
    return 0


def parse_ranks(tokens: list[str]) -> list[tuple[int, float]]:
    """[(3, 0.5), (5, -0.5)] for ["3+", "5-"]; "3++" and "3--" double, "3=0.8" is explicit."""
    out = []
    for t in tokens:
        m = _RANK.match(t.strip())
        if not m:
            raise LoomError(f"{t!r}: a rank is N+, N++, N-, N-- or N=WEIGHT (N a variant of the head generation)")
        weight = float(m.group(3)) if m.group(3) is not None else RANK_WEIGHTS[m.group(2)]
        out.append((int(m.group(1)), weight))
    return out


def cmd_rank(args) -> int:  # noqa: ANN001
    ranks = parse_ranks(args.ranks)
    _emit(args, _with_session(args, lambda c, s: c.steer(s, ranks, momentum=args.momentum, rate=args.rate,
                                                         count=args.count)))
    return 0


def cmd_select(args) -> int:  # noqa: ANN001
    _emit(args, _with_session(args, lambda c, s: c.select(s, args.variant, rate=args.rate, count=args.count)))
    return 0


def cmd_mate(args) -> int:  # noqa: ANN001
    weights = [float(w) for w in args.weights.split(",")] if args.weights else []
    mode = "average" if args.average or weights else "random"
    _emit(args, _with_session(args, lambda c, s: c.mate(s, args.parents, mode=mode, weights=weights,
                                                        by_gene=args.by_gene, count=args.count)))
    return 0


def cmd_undo(args) -> int:  # noqa: ANN001
    _emit(args, _with_session(args, lambda c, s: c.undo(s, args.generation)))
    return 0


def cmd_check(args) -> int:  # noqa: ANN001
    _emit(args, _with_session(args, lambda c, s: c.check(s, args.generation, again=args.again)))
    return 0


def cmd_lock(args) -> int:  # noqa: ANN001
    from . import _show

    names = list(args.names)
    unlock = args.evolve_command == "unlock"
    s = _with_session(args, lambda c, sid: c.lock(sid, [] if unlock else names, unlock=names if unlock else []))
    if args.json:
        _show.print_json({"session": s.session_id, "locked": list(s.locked_genes)})
    else:
        what = ", ".join(s.locked_genes) if s.locked_genes else "nothing"
        _show.console.print(f"{'unlocked' if unlock else 'locked'} {', '.join(names)}; locked now: {what}")
    return 0


def cmd_commit(args) -> int:  # noqa: ANN001
    from . import _show

    r = _with_session(args, lambda c, s: c.commit(s, args.variant, author=args.author, message=args.message))
    if args.json:
        _show.print_json({"revision": r.revision, "variant": variant_json(r.variant)})
    else:
        _show.console.print(f"committed variant {r.variant.variant_id} as revision {r.revision}")
    return 0


def cmd_sheet(args) -> int:  # noqa: ANN001
    from . import _show

    data = _with_session(args, lambda c, s: c.contact_sheet(s, args.generation, check=args.check))
    out = Path(args.output or _run_dir(args) / SHEET_FILE)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(data)
    _show.console.print(f"wrote the contact sheet to {out}")
    return 0


def cmd_lineage(args) -> int:  # noqa: ANN001
    from . import _show

    with _client(args) as client:
        sid = _session_id(args, client)
        head = client.session(sid).session.head_generation
        generations = list(client.iter_lineage(sid))
        operations = list(client.iter_operations(sid))
        png = client.lineage_png(sid) if args.output else b""
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_bytes(png)
    if args.json:
        _show.print_json({"session": sid, "head": head,
                          "generations": [generation_json(g) for g in generations],
                          "operations": [{"index": o.index, "operation": o.name,
                                          "settings": json.loads(o.settings_json)} for o in operations]})
        return 0
    rows = []
    for g in generations:
        committed = ", ".join(f"{v.variant_id}→r{v.committed_revision}" for v in [g.origin, *g.variants]
                              if v.HasField("committed_revision"))
        rows.append([("▶ " if g.number == head else "  ") + str(g.number),
                     g.parent if g.HasField("parent") else "", _operator(g.operator), f"{g.rate:g}",
                     " ".join(g.origin.parents), len(g.variants), committed])
    _show.table(f"session {sid}: lineage (head {head})",
                ["generation", "parent", "operator", "rate", "origin from", "variants", "committed"], rows)
    if args.output:
        _show.console.print(f"wrote the lineage drawing to {args.output}")
    return 0


# -- exporting a variant (issue 12, item 6) -------------------------------------------------------------------------
#: Export formats by file suffix, for `export -o FILE` without --format.
EXPORT_SUFFIXES = {".step": "step", ".stp": "step", ".stl": "stl", ".glb": "glb"}


def cmd_export(args) -> int:  # noqa: ANN001
    """A variant's form as a file, nothing committed: STEP (exact surface, m), STL (mm) or GLB (m); printable."""
    from loom.models.form import parse_scale

    from . import _show

    fmt = args.format
    if not fmt:
        fmt = EXPORT_SUFFIXES.get(Path(args.output).suffix.lower()) if args.output else None
        if fmt is None:
            raise LoomError(f"export: give --format step, stl or glb (or an -o file ending in "
                            f"{', '.join(EXPORT_SUFFIXES)}), not {args.output or 'nothing'}")
    scale = parse_scale(args.scale) if args.scale else None
    r = _with_session(args, lambda c, s: c.export(s, args.variant, format=fmt, printable=args.printable,
                                                  scale=scale, wall_thickness_mm=args.thickness,
                                                  resolution=args.resolution))
    out = Path(args.output or f"variant-{r.variant_id}.{fmt}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(r.file.data)
    solid = args.printable or scale is not None
    if args.json:
        _show.print_json({"variant": r.variant_id, "file": str(out), "format": fmt, "media_type": r.file.media_type,
                          "size_bytes": len(r.file.data), "sha256": r.file.sha256, "printable": solid,
                          "scale": args.scale or "1:1"})
    else:
        what = (f"a printable solid at {args.scale or '1:1'}" if solid else
                {"step": "the exact surface", "stl": "the skin", "glb": "the skin"}[fmt])
        unit = {"step": "m", "stl": "mm", "glb": "m"}[fmt]
        _show.console.print(f"wrote variant {r.variant_id} as {fmt.upper()} ({what}, {unit}) to {out} "
                            f"({len(r.file.data)} bytes)")
    return 0


def _add_export(add) -> None:  # noqa: ANN001
    p = add("export", cmd_export, "a variant's form as a file, without committing it (STEP m, STL mm, GLB m)")
    p.add_argument("variant", metavar="N|G.N")
    p.add_argument("--format", choices=["step", "stl", "glb"], default=None,
                   help="default: from the -o file's suffix")
    p.add_argument("-o", "--output", default="", help="the file (default: variant-G.N.FORMAT here)")
    p.add_argument("--printable", action="store_true",
                   help="the skin thickened inward into a closed, watertight solid (stl, glb)")
    p.add_argument("--scale", default="", help="model:real, e.g. 1:10 (implies --printable)")
    p.add_argument("--thickness", type=float, default=None, help="wall thickness of the print, mm (default 2)")
    p.add_argument("--resolution", type=int, default=None, help="samples per direction of the solid (default 96)")


# -- the interactive loop -------------------------------------------------------------------------------------------
HELP = """commands: start GENES [--seed N] | mutate [--rate R] | rate R | rank 3+ 5- ... | select N
          mate 2 7 [--average] [--weights 2,1] | undo [G] | check | commit N | sheet [-o FILE]
          lock GENE|GROUP ... | unlock GENE|GROUP ...
          lineage [-o FILE] | show | sessions | help | quit      (arrow keys edit and recall lines)"""
#: The interactive loop's history, in the run folder; kept across sessions.
HISTORY_FILE = "evolve_history"
HISTORY_LENGTH = 1000


def _line_editing(history: Path):  # noqa: ANN202
    """GNU readline's editing and history for input(), if this Python has it; a function that saves the history."""
    try:
        import readline
    except ImportError:  # a Python built without readline: plain input() still works
        return lambda: None
    readline.set_history_length(HISTORY_LENGTH)
    try:
        readline.read_history_file(history)
    except OSError:
        pass

    def save() -> None:
        try:
            history.parent.mkdir(parents=True, exist_ok=True)
            readline.write_history_file(history)
        except OSError:
            pass

    return save


def cmd_interactive(args) -> int:  # noqa: ANN001
    from . import _show

    parser = argparse.ArgumentParser(prog="evolve>", add_help=False, exit_on_error=False)
    sub = parser.add_subparsers(dest="evolve_command", required=True)
    _add_operations(sub)
    _add_start(sub)
    rate: float | None = None
    sheet = _run_dir(args) / SHEET_FILE
    save_history = _line_editing(_run_dir(args) / HISTORY_FILE)
    _show.console.print(HELP)
    try:
        return _loop(args, parser, sheet, rate)
    finally:
        save_history()


def _loop(args, parser, sheet: Path, rate: float | None) -> int:  # noqa: ANN001
    from . import _show

    while True:
        try:
            line = input("evolve> ").strip()
        except EOFError:
            return 0
        if not line:
            continue
        if line in ("quit", "exit", "q"):
            return 0
        if line in ("help", "?"):
            _show.console.print(HELP)
            continue
        words = shlex.split(line)
        if words[0] == "rate":
            try:
                rate = float(words[1])
            except (IndexError, ValueError):
                _show.console.print("rate takes one number, e.g. rate 2.5")
                continue
            _show.console.print(f"rate {rate:g} for the next generations")
            continue
        try:
            sub_args = parser.parse_args(words)
        except (argparse.ArgumentError, SystemExit) as exc:
            _show.console.print(f"{exc}; {HELP}" if isinstance(exc, argparse.ArgumentError) else HELP)
            continue
        for key in ("evolution", "session", "run_dir", "solver"):
            setattr(sub_args, key, getattr(args, key, ""))
        if rate is not None and getattr(sub_args, "rate", "absent") is None:
            sub_args.rate = rate
        try:
            sub_args.func(sub_args)
            if sub_args.evolve_command == "start":  # later commands work on the session just started
                args.session = sub_args.session
            if sub_args.evolve_command in ("start", "mutate", "rank", "select", "mate", "undo", "check") \
                    and not args.no_sheet:
                sub_args.output, sub_args.generation, sub_args.check = str(sheet), None, False
                cmd_sheet(sub_args)
        except LoomError as exc:
            _show.console.print(f"✗ {exc.message}")


# -- the parser -----------------------------------------------------------------------------------------------------
def _add_start(sub) -> None:  # noqa: ANN001
    s = sub.add_parser("start", help="start a session over a gene spec (YAML)")
    s.set_defaults(func=cmd_start)
    s.add_argument("genes", help="the gene spec, e.g. examples/door/genes.yaml")
    s.add_argument("--seed", type=int, default=None, help="default: a random one (printed)")
    s.add_argument("--rate", type=float, default=None, help="the mutation rate of generation 0 (default 1)")
    s.add_argument("--count", type=int, default=None, help="variants a generation, 1 to 24 (default 8; the sheet grows to 4 x 4, 5 x 5)")
    s.add_argument("--check", action="store_true", help="check every new generation by dry runs as it is made")
    s.add_argument("--author", default="cli")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.add_argument("--seed-step", default="", metavar="STEP",
                   help="a designer's surface (STEP, one B-spline face) as the origin; the lattice is built around it")


def _add_operations(sub) -> None:  # noqa: ANN001
    def add(name: str, func, help: str) -> argparse.ArgumentParser:  # noqa: ANN001
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        p.add_argument("--json", action="store_true", help="machine-readable output")
        return p

    def gen_opts(p: argparse.ArgumentParser, *, count: bool = True) -> None:
        p.add_argument("--rate", type=float, default=None, help="the mutation rate (kept for later generations)")
        if count:
            p.add_argument("--count", type=int, default=None, help="variants, 1 to 24 (default 8)")

    p = add("mutate", cmd_mutate, "a new generation of mutants around the origin")
    gen_opts(p)
    p = add("rank", cmd_rank, "rank the head generation (3+ liked, 5- disliked, 3++ / 5-- twice, 3=0.8) and steer")
    p.add_argument("ranks", nargs="+", metavar="N+|N-")
    p.add_argument("--momentum", type=float, default=None, help="B: the share of the old direction kept")
    gen_opts(p)
    p = add("select", cmd_select, "make a variant (N of the head generation, or G.N) the new origin")
    p.add_argument("variant")
    gen_opts(p)
    p = add("mate", cmd_mate, "mate two or more variants (random selection, or --average)")
    p.add_argument("parents", nargs="+", metavar="N|G.N")
    p.add_argument("--average", action="store_true", help="weighted averaging: one child")
    p.add_argument("--weights", default="", help="weights of the parents, comma-separated (implies --average)")
    p.add_argument("--by-gene", action="store_true", help="random selection per gene instead of per group")
    p.add_argument("--count", type=int, default=None, help="children of random selection, 1 to 24 (default 8)")
    p = add("undo", cmd_undo, "back to the head's parent generation, or to generation G")
    p.add_argument("generation", type=int, nargs="?", default=None)
    p = add("check", cmd_check, "the network's verdicts on a generation, by dry runs")
    p.add_argument("--generation", type=int, default=None)
    p.add_argument("--again", action="store_true", help="check members already checked again")
    p = add("commit", cmd_commit, "commit a variant: one real propagation, one revision")
    p.add_argument("variant")
    p.add_argument("--author", default="cli")
    p.add_argument("-m", "--message", default="")
    p = add("sheet", cmd_sheet, "a PNG contact sheet of a generation (origin at the centre)")
    p.add_argument("-o", "--output", default="", help=f"the PNG (default: the run folder's {SHEET_FILE})")
    p.add_argument("--generation", type=int, default=None)
    p.add_argument("--check", action="store_true", help="check verdicts first, so every label has them")
    p = add("lineage", cmd_lineage, "the session's tree of generations (and -o a PNG drawing of it)")
    p.add_argument("-o", "--output", default="")
    for name, verb in (("lock", "lock genes or groups (by name, path or group): every operator keeps them as "
                                "they are"), ("unlock", "unlock genes or groups locked before")):
        p = add(name, cmd_lock, verb)
        p.add_argument("names", nargs="+", metavar="GENE|GROUP")
    p = add("show", cmd_show, "a generation: its variants, parents and verdicts")
    p.add_argument("--generation", type=int, default=None)
    add("sessions", cmd_sessions, "every session the service keeps")
    _add_export(add)


def register(sub) -> None:  # noqa: ANN001
    """Add ``loom evolve`` to the CLI's subcommands."""
    p = sub.add_parser("evolve", help="interactive form synthesis (the evolution service)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=cmd_interactive, json=False)
    p.add_argument("--evolution", default="", help="the evolution service's host:port (env LOOM_EVOLUTION; "
                                                   "default: the one `loom evolve serve` started)")
    p.add_argument("--session", default="", help="the session (env LOOM_EVOLUTION_SESSION; default: the newest)")
    p.add_argument("--no-sheet", action="store_true", help="interactive: do not render a sheet after each step")
    evolve = p.add_subparsers(dest="evolve_command", metavar="EVOLVE_COMMAND")
    s = evolve.add_parser("serve", help="start the evolution service in the background against the running project")
    s.set_defaults(func=cmd_serve)
    s.add_argument("--state-dir", default="", help="folder of its SQLite file (default: the run folder's evolution/)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=0, help="default: any free one")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s = evolve.add_parser("stop", help="stop the background evolution service")
    s.set_defaults(func=cmd_stop)
    _add_start(evolve)
    _add_operations(evolve)
