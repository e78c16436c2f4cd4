"""The ``loom`` command line.

    loom up PROJECT            start a project: each model in its own process, and the solver
    loom status | down         what runs where, and whether it is healthy | stop it
    loom describe [MODEL]      the project, or one model's parameters
    loom get [PATH...]         values, at the head or --revision N
    loom set PATH=VALUE...     propagate a change set ('glass.thickness=4.5 mm')
    loom run SCENARIO          run a scenario; 'N passed, N failed'; exit 1 on a failure (--from defaults, --junit F)
    loom log | diff A [B] | revert N
    loom replay JOURNAL        re-apply a journal to the running project; list what differs
    loom export [-o FILE]      the journal as a scenario
    loom graph [-o FILE]       a picture of the models and their connections (.png, .svg or .pdf)
    loom modbus serve | poll MAP   the project on Modbus TCP: a server for panels, a poller of devices
    loom philote serve MODEL | --project   a model, or the running project, as a Philote discipline (OpenMDAO)
    loom evolve ...            interactive evolution of the door's form (see `loom evolve --help`)
    loom web                   the workbench in the browser: the project live, the door in 3-D, evolution

Reading commands take ``--json``.  Errors are one line on stderr and exit code 1
(2 for a usage error); never a traceback.  With ``--json`` (any command) the line
is JSON: {"error": {"code": ..., "reason": ..., "message": ..., "metadata": {...}}}.
A model that timed out names the setting to raise; a model that raised, in a
process `loom up` runs, names the log that holds its traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from loom._exceptions import LoomError, NotFoundError
from loom.values import describe as describe_value

__all__ = ["main"]


class UsageError(LoomError):
    """The command was given something it cannot use (found by the CLI itself, before any call)."""

    reason = "USAGE"


#: The gRPC-style code of the CLI's own errors (the others' come from loom._status).
_CLI_CODES = {"USAGE": "INVALID_ARGUMENT", "PROJECT_NOT_RUNNING": "FAILED_PRECONDITION",
              "PROJECT_ALREADY_RUNNING": "FAILED_PRECONDITION"}


def _client(args):  # noqa: ANN001, ANN202
    from ._up import solver_client

    return solver_client(args)


# -- commands ---------------------------------------------------------------------
def cmd_up(args) -> int:  # noqa: ANN001
    from . import _show
    from ._up import up

    if args.json:
        info = up(args)
    else:  # the door takes seconds (CadQuery): show that something happens
        with _show.err_console.status(f"starting {args.project}: every model in its own process, then the solver"):
            info = up(args)
    if args.json:
        _show.print_json(info)
        return 0
    _status_table(info)
    _show.console.print(f"solver at {info['solver']}; `loom down` stops the project")
    return 0


def _status_table(info: dict[str, Any]) -> None:
    from . import _show

    if not info["running"]:
        _show.console.print(f"no project is running in {info['run_dir']}/")
        if info.get("message"):  # what an earlier launcher left behind
            _show.console.print(info["message"])
        return
    # a child the launcher gave up on says so in place of "exited", and below the table where its log is
    given_up = {s["name"]: s["state"] for s in info["services"] if s.get("state", "running") not in
                ("running", "restarting")}
    rows = [[s["name"], s["kind"], s["address"], s["pid"] or "",
             given_up[s["name"]].partition(":")[0] if s["name"] in given_up else s["process"], s["health"],
             s["restarts"], s["run"]] for s in info["services"]]
    _show.table(f"{info['name']} ({info['project']})",
                ["name", "kind", "address", "pid", "process", "health", "restarts", "class"], rows)
    for name, state in given_up.items():
        _show.console.print(f"{name}: {state}")


def cmd_down(args) -> int:  # noqa: ANN001
    from . import _show
    from ._up import down

    result = down(args)
    if args.json:
        _show.print_json(result)
    else:
        _show.console.print(result["message"])
    return 0


def cmd_status(args) -> int:  # noqa: ANN001
    from . import _show
    from ._up import status

    info = status(args)
    if args.json:
        _show.print_json(info)
    else:
        _status_table(info)
    unhealthy = [s for s in info["services"] if s["health"] != "SERVING"]
    return 0 if info["running"] and not unhealthy else 1


def cmd_describe(args) -> int:  # noqa: ANN001
    from loom.units import format_unit
    from . import _show

    with _client(args) as client:
        info = client.describe()
    if args.model:
        if args.model not in info.models:
            raise NotFoundError(f"{args.model}: no such model (the project has {', '.join(info.models)})")
        iface = info.models[args.model]
        rows = []
        for p in iface.parameters:
            bounds = "" if p.minimum is None and p.maximum is None else (
                f"[{'' if p.minimum is None else f'{p.minimum:g}'}, {'' if p.maximum is None else f'{p.maximum:g}'}]")
            if p.choices:
                bounds = " | ".join(p.choices)
            path = f"{args.model}.{p.name}"
            role = "input" if p.is_input else "output"
            if p.is_input and path not in info.free_inputs:
                role = "input (driven)"
            rows.append([p.name, role, p.type.name.lower(), format_unit(p.unit), bounds, describe_value(p.default, p.unit) if p.default is not None else "",
                         p.description])
        if args.json:
            _show.print_json({"model": args.model, "address": info.addresses[args.model],
                              "interface": {"name": iface.name, "version": iface.version,
                                            "parameters": [{"name": p.name, "causality": p.causality.name.lower(),
                                                            "type": p.type.name.lower(), "unit": p.unit,
                                                            "minimum": p.minimum, "maximum": p.maximum,
                                                            "choices": list(p.choices), "shape": list(p.shape),
                                                            "default": p.default, "description": p.description}
                                                           for p in iface.parameters],
                                            "dependencies": {k: list(v) for k, v in iface.dependencies.items()}}})
            return 0
        _show.table(f"{args.model}: {iface.name} v{iface.version} at {info.addresses[args.model]}",
                    ["parameter", "role", "type", "unit", "bounds", "default", "description"], rows)
        return 0
    if args.json:
        _show.print_json({"name": info.name, "project_file": info.project_file, "head_revision": info.head_revision,
                          "models": {n: {"address": info.addresses[n], "class": info.runs[n],
                                         "inputs": len(i.inputs), "outputs": len(i.outputs)}
                                     for n, i in info.models.items()},
                          "connections": [{"target": c.target, "sources": list(c.sources),
                                           "expression": c.expression, "line": c.line} for c in info.connections],
                          "loops": [list(lp) for lp in info.loops], "free_inputs": info.free_inputs})
        return 0
    _show.table(f"{info.name}: {info.project_file} (head revision {info.head_revision})",
                ["model", "class", "address", "inputs", "outputs"],
                [[n, info.runs[n] or "remote", info.addresses[n], len(i.inputs), len(i.outputs)]
                 for n, i in info.models.items()])
    _show.table("connections", ["target", "source", "line"],
                [[c.target, c.expression, c.line] for c in info.connections])
    if info.loops:
        _show.console.print("coupled loops: " + "; ".join(" ⇄ ".join(lp) for lp in info.loops))
    _show.console.print(f"free inputs: {', '.join(info.free_inputs)}")
    return 0


def cmd_get(args) -> int:  # noqa: ANN001
    from . import _show

    with _client(args) as client:
        revision, values = client.get_values(args.paths, revision=args.revision, blob_data=bool(args.output))
    if args.output:
        blobs = [(p, v) for p, (v, _) in values.items() if hasattr(v, "media_type")]
        if len(blobs) != 1:
            raise UsageError(f"-o writes one blob; the paths given hold {len(blobs)}")
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_bytes(blobs[0][1].data)
        _show.console.print(f"wrote {blobs[0][0]} ({describe_value(blobs[0][1])}) to {args.output}")
        return 0
    if args.json:
        _show.print_json({"revision": revision, "values": {p: {"value": v, "unit": u} for p, (v, u) in values.items()}})
        return 0
    from loom.units import format_unit

    _show.table(f"revision {revision}", ["parameter", "value", "unit"],
                [[p, describe_value(v, u).removesuffix(f" {format_unit(u)}") if u else describe_value(v),
                  format_unit(u)] for p, (v, u) in values.items()])
    return 0


def _parse_assignments(items: Sequence[str]) -> dict[str, Any]:
    changes: dict[str, Any] = {}
    for item in items:
        path, sep, text = item.partition("=")
        if not sep or not path.strip():
            raise UsageError(f"{item!r}: expected model.parameter=value")
        text = text.strip()
        value: Any = text
        if text.startswith("["):
            try:
                import numpy as np

                value = np.array(json.loads(text), dtype=float)
            except (ValueError, TypeError) as exc:
                raise UsageError(f"{path}: {text!r} is not a JSON array of numbers") from exc
        changes[path.strip()] = value
    return changes


def cmd_set(args) -> int:  # noqa: ANN001
    from . import _show

    changes = _parse_assignments(args.assignments)
    if not changes:
        raise UsageError("nothing to set: give model.parameter=value")

    def on_event(event) -> None:  # noqa: ANN001
        line = _show.event_line(event)
        if line:
            _show.console.print(line)

    with _client(args) as client:
        result = client.propagate(changes, author=args.author, message=args.message, dry_run=args.dry_run,
                                  base_revision=args.base, on_event=None if args.json else on_event)
    # The engine commits nothing for a change set that changes nothing, and answers with the head.
    if args.json:
        _show.print_json({"revision": result.revision, "changed": bool(result.changes), "dry_run": result.dry_run,
                          "seconds": result.seconds, "evaluated_models": result.evaluated_models,
                          "changes": [{"path": c.path, "old": c.old, "new": c.new, "unit": c.unit}
                                      for c in result.changes]})
        return 0
    if not result.changes:
        _show.console.print(f"nothing changed: revision {result.revision} already has these values"
                            + (" (dry run)" if result.dry_run else ""))
        return 0
    _show.changes_table(result.changes, title=("dry run: " if result.dry_run else f"revision {result.revision}: ")
                        + f"{len(result.changes)} values changed")
    return 0


def _count(text: str) -> int:
    """A number of things: 0 or more."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give 0 or more") from None
    return n


def _start(text: str) -> str | int:
    """--from: head, defaults or a revision number."""
    from loom.scenario import start_revision

    try:
        start_revision(text)
    except LoomError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None
    return text if text in ("head", "defaults") else int(text)


def _write_junit(args, scenario, results, error: LoomError | None = None) -> None:  # noqa: ANN001
    from loom import scenario as sc
    from . import _show

    out = Path(args.junit)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(sc.junit_xml(scenario, results, error=error), encoding="utf-8")
    if not args.json:
        _show.console.print(f"wrote the JUnit XML report to {out}")


def cmd_run(args) -> int:  # noqa: ANN001
    from loom import scenario as sc
    from . import _show
    from ._up import explain

    try:  # the scenario is checked whole against the project before anything commits
        scenario = sc.load_scenario(args.scenario)
        client = _client(args)
    except LoomError as exc:
        if args.junit:
            _write_junit(args, args.scenario, [], exc)
        raise
    with client:
        runner = sc.Runner(scenario, client, author=args.author, start=args.start)
        try:
            runner.prepare()
        except LoomError as exc:
            if args.junit:
                _write_junit(args, scenario, [], exc)
            raise
        if not args.json and args.start != "head":
            where = "the defaults" if args.start == "defaults" else f"revision {args.start}"
            _show.console.print(f"↺ reverted to {where} as revision {runner.reverted}" if runner.reverted else
                                f"↺ revision {runner.started_at} already has the free inputs of {where}")
        results = []
        for i in range(1, len(scenario.steps) + 1):
            r = runner.step(i)
            if r.exception is not None:
                hint, _ = explain(r.exception, args)
                r.error = f"{r.error}; {hint}" if hint else r.error
            results.append(r)
            if args.json:
                continue
            if r.passed:  # one line a step, however long: people grep it, and copy the log paths in it
                _show.console.print(f"✓ step {i}: {r.step.name} — {r.checked} expectations hold (revision {r.revision})",
                                    soft_wrap=True, markup=False)
            else:
                problems = ([r.error] if r.error else []) + r.failures
                _show.console.print(f"✗ step {i}: {r.step.name} — " + "; ".join(problems), soft_wrap=True,
                                    markup=False)
    passed = sum(r.passed for r in results)
    failed = len(results) - passed
    if args.junit:
        _write_junit(args, scenario, results)
    if args.json:
        _show.print_json({"passed": passed, "failed": failed, "started_at": runner.started_at,
                          "reverted": runner.reverted, "steps": [
                              {"name": r.step.name, "passed": r.passed, "revision": r.revision,
                               "failures": r.failures, "error": r.error} for r in results]})
    else:
        _show.console.print(f"{passed} passed, {failed} failed")
    return 0 if failed == 0 else 1


def set_text(path: str, value: Any, unit: str, typed: str = "") -> str:
    """One entry of a change set as `loom log` shows it: as its author typed it when that was in another unit
    ("pipe.static_head=20 ft"), else in the parameter's unit."""
    return f"{path}={typed}" if typed else f"{path}={describe_value(value, unit)}"


def cmd_log(args) -> int:  # noqa: ANN001
    from . import _show

    with _client(args) as client:
        revisions = client.log(limit=args.limit, include_changes=args.changes)
        info = client.describe()
    if args.json:
        _show.print_json([{"revision": r.revision, "commit_time": r.commit_time.isoformat() + "Z",
                           "author": r.author, "message": r.message, "change_set": r.change_set,
                           **({"typed": r.typed} if r.typed else {}),
                           "change_count": r.change_count, "timings": r.timings,
                           **({"changes": [{"path": c.path, "old": c.old, "new": c.new, "unit": c.unit}
                                           for c in r.changes]} if args.changes else {})} for r in revisions])
        return 0

    def unit(path: str) -> str:
        spec = info.find(path)
        return spec.unit if spec is not None else ""

    _show.table("journal", ["revision", "committed (UTC)", "author", "message", "set", "changed", "slowest model"],
                [[r.revision, r.commit_time.strftime("%Y-%m-%d %H:%M:%S"), r.author, r.message,
                  ", ".join(set_text(p, v, unit(p), r.typed.get(p, "")) for p, v in r.change_set.items()),
                  r.change_count,
                  (lambda t: f"{t[0]} {t[1] * 1000:.0f} ms")(max(r.timings.items(), key=lambda kv: kv[1]))
                  if r.timings else ""] for r in revisions])
    return 0


def cmd_diff(args) -> int:  # noqa: ANN001
    from . import _show

    with _client(args) as client:
        changes = client.diff(args.from_revision, args.to_revision)
    if args.json:
        _show.print_json([{"path": c.path, "old": c.old, "new": c.new, "unit": c.unit} for c in changes])
        return 0
    _show.changes_table(changes, title=f"revision {args.from_revision} → {'head' if args.to_revision is None else args.to_revision}")
    return 0


def cmd_revert(args) -> int:  # noqa: ANN001
    from . import _show

    with _client(args) as client:
        revision = client.revert(args.revision, author=args.author, base_revision=args.base)
    if revision is None:
        _show.console.print(f"the head already has the free inputs of revision {args.revision}; nothing to do")
        return 0
    _show.changes_table(revision.changes, title=f"revision {revision.revision}: reverted to {args.revision}")
    return 0


def cmd_replay(args) -> int:  # noqa: ANN001
    from loom.replay import replay_journal
    from . import _show

    with _client(args) as client:
        report = replay_journal(Path(args.journal), client, author=args.author,
                                progress=not args.json)
    if args.json:
        _show.print_json(report)
    else:
        if report["differences"]:
            _show.table("values that differ from the journal", ["recorded revision", "parameter", "recorded", "now"],
                        [[d["revision"], d["path"], d["recorded"], d["now"]] for d in report["differences"]])
        _show.console.print(f"replayed {report['replayed']} revisions: {len(report['differences'])} values differ")
    return 0 if not report["differences"] else 1


def cmd_export(args) -> int:  # noqa: ANN001
    from loom import scenario as sc
    from . import _show

    with _client(args) as client:
        info = client.describe()
        revisions = list(reversed(client.log(include_changes=True)))
    specs = {f"{m}.{p.name}": p for m, i in info.models.items() for p in i.parameters}
    text = sc.export(revisions, specs, project=info.project_file)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(text)
        _show.err_console.print(f"wrote {len(revisions)} revisions as a scenario to {args.output}")
    else:
        sys.stdout.write(text)
    return 0


#: What `loom graph` writes, chosen by the output's suffix.
GRAPH_FORMATS = ("png", "svg", "pdf")


def project_interfaces(project) -> dict[str, Any]:  # noqa: ANN001
    """Every model's interface without a running project: hosted models (``run:``) instantiated in this
    process, as the model host would; served models (``address:``) asked over gRPC, as the solver would."""
    from loom.client import GrpcModelClient
    from loom.services.model_host import instantiate

    interfaces: dict[str, Any] = {}
    for name, decl in project.models.items():
        if decl.run:
            interfaces[name] = instantiate(decl.run, dict(decl.options or {})).interface
            continue
        client = GrpcModelClient(decl.address, name=name)
        try:
            interfaces[name] = client.describe(timeout=10.0)
        finally:
            client.close()
    return interfaces


def graph_format(output: Path) -> str:
    """png, svg or pdf, by the suffix of ``output``; UsageError for any other."""
    fmt = output.suffix.lower().lstrip(".")
    if fmt not in GRAPH_FORMATS:
        raise UsageError(f"{output}: the format is chosen by the suffix: .png, .svg or .pdf")
    return fmt


def draw_graph(graph, output: Path, *, title: str) -> None:  # noqa: ANN001
    """``graph`` (a ModelGraph) drawn to ``output`` in the format of its suffix."""
    fmt = graph_format(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    graph.draw(output, title=title, format=fmt)


def cmd_graph(args) -> int:  # noqa: ANN001
    from loom.project import bind, load_project
    from . import _show

    output = Path(args.output)
    fmt = graph_format(output)  # before any model is loaded
    if args.project:  # nothing need run: the file's models are loaded here
        project = load_project(Path(args.project))
        interfaces = project_interfaces(project)
    else:
        with _client(args) as client:
            info = client.describe()
        project, interfaces = load_project(info.project_file), info.models
    bound = bind(project, interfaces)
    draw_graph(bound.graph, output, title=project.name)
    if args.json:
        _show.print_json({"output": str(output), "format": fmt,
                          "models": list(interfaces), "project": str(project.path)})
    else:
        _show.console.print(f"wrote the graph of {len(interfaces)} models to {output}")
    return 0


# -- parser -----------------------------------------------------------------------
class _Version(argparse.Action):
    """``loom --version``: looked up in the installed distribution's metadata only when asked."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: ANN001
        import loom

        print(f"loom {loom.__version__} (distribution loom-mdo)")  # on stdout, as argparse's own version action
        parser.exit()


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are JSON too when the command line asks for --json."""

    #: Set by main() from the command line, before parsing.
    json_errors = False

    def error(self, message: str):  # noqa: ANN201
        if _Parser.json_errors:
            _print_error_json("INVALID_ARGUMENT", "USAGE", f"{self.prog}: {message}", {})
            self.exit(2)
        super().error(message)


class _Command(_Parser):
    """A subcommand's parser: every command takes --json (shown where the output has a JSON form)."""

    def __init__(self, *args: Any, **kw: Any) -> None:
        kw.setdefault("conflict_handler", "resolve")  # a command's own --json replaces this hidden one
        super().__init__(*args, **kw)
        self.add_argument("--json", action="store_true", help=argparse.SUPPRESS)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="loom", description="Wire engineering models together.",
                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n")[1])
    parser.add_argument("--version", action=_Version, help="the version of Loom and its distribution, then exit")
    parser.add_argument("--run-dir", default="", help="where `loom up` keeps its run file (env LOOM_RUN_DIR; .loom)")
    parser.add_argument("--solver", default="", help="the solver's host:port (env LOOM_SOLVER; default: the running "
                                                     "project's)")
    tls = parser.add_argument_group("a secured project (docs/security.md)")
    tls.add_argument("--tls-ca", default="", help="the project CA's certificate (env LOOM_TLS_CA; default: the "
                                                  "running project's)")
    tls.add_argument("--tls-cert", default="", help="your certificate, for mutual TLS (env LOOM_TLS_CERT)")
    tls.add_argument("--tls-key", default="", help="its key (env LOOM_TLS_KEY)")
    tls.add_argument("--token-file", default="", help="a file holding your token (else env LOOM_TOKEN)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Command)

    def add(name: str, func, help: str, *, reads: bool = False) -> argparse.ArgumentParser:  # noqa: ANN001
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        p.add_argument("--json", action="store_true", help="machine-readable output" if reads else argparse.SUPPRESS)
        return p

    p = add("up", cmd_up, "start a project: every model in its own process on loopback, and the solver", reads=True)
    p.add_argument("project", help="the project file")
    p.add_argument("--port", type=int, default=0, help="the solver's port (default: any free one)")
    p.add_argument("--state-dir", default="", help="the journal's folder (default: the project file's `state:`)")
    add("down", cmd_down, "stop the running project", reads=True)
    add("status", cmd_status, "what runs where, and whether it is healthy", reads=True)
    p = add("describe", cmd_describe, "the project, or one model's parameters", reads=True)
    p.add_argument("model", nargs="?")
    p = add("get", cmd_get, "values of parameters (all, a model's, or given paths)", reads=True)
    p.add_argument("paths", nargs="*")
    p.add_argument("--revision", type=int, default=None, help="a past revision, 0 for the defaults (default: the head)")
    p.add_argument("-o", "--output", default="", help="write the one blob value to this file")
    p = add("set", cmd_set, "propagate a change set, e.g. form.b_pillar_scale=1.4 'glass.thickness=4.5 mm'",
            reads=True)
    p.add_argument("assignments", nargs="+", metavar="PATH=VALUE")
    p.add_argument("--dry-run", action="store_true", help="evaluate and report, commit nothing")
    p.add_argument("--base", type=int, default=None, help="fail unless the head is this revision")
    p.add_argument("--author", default="cli")
    p.add_argument("-m", "--message", default="")
    p = add("run", cmd_run, "run a scenario file against the running project", reads=True)
    p.add_argument("scenario")
    p.add_argument("--author", default="scenario")
    p.add_argument("--from", dest="start", type=_start, default="head", metavar="defaults|head|N",
                   help="revert every free input to the defaults or revision N first, as one revision (default: "
                        "run on the head as it is)")
    p.add_argument("--junit", default="", metavar="FILE", help="also write the results as JUnit XML, for CI")
    p = add("log", cmd_log, "the journal, newest first", reads=True)
    p.add_argument("--limit", type=_count, default=0, help="the newest N revisions (default: all)")
    p.add_argument("--changes", action="store_true", help="with every changed value")
    from ._trace import cmd_trace
    p = add("trace", cmd_trace, "the waterfall of a revision's propagation: model, start, duration, iterations",
            reads=True)
    p.add_argument("revision", type=int, nargs="?", default=None, help="the revision (default: the head)")
    p = add("diff", cmd_diff, "values that differ between two revisions", reads=True)
    p.add_argument("from_revision", type=int)
    p.add_argument("to_revision", type=int, nargs="?", default=None)
    p = add("revert", cmd_revert, "restore the free inputs of a past revision, as a new revision")
    p.add_argument("revision", type=int)
    p.add_argument("--base", type=int, default=None)
    p.add_argument("--author", default="cli")
    p = add("replay", cmd_replay, "re-apply a journal to the running project and list every value that differs",
            reads=True)
    p.add_argument("journal", help="a journal file (journal.sqlite3)")
    p.add_argument("--author", default="replay")
    p = add("export", cmd_export, "the journal as a scenario (YAML)")
    p.add_argument("-o", "--output", default="")
    p = add("graph", cmd_graph, "a picture of the models and their connections (PNG, SVG or PDF by the suffix)")
    p.add_argument("-o", "--output", default="graph.png", help="the picture: .png, .svg or .pdf")
    p.add_argument("--project", default="", help="a project file, drawn with nothing running: its hosted models are "
                                                 "loaded in this process (default: the running project)")
    from ._modbus import register as register_modbus

    register_modbus(sub)  # loom modbus serve | poll MAP
    from ._philote import register as register_philote

    register_philote(sub)  # loom philote serve MODEL | --project
    from ._journal import register as register_journal

    register_journal(sub)  # loom resolve | journal stats | journal prune
    from ._security import register as register_security

    register_security(sub)  # loom certs init | issue | list ; loom token create | list | revoke
    from ._evolve import register as register_evolve

    register_evolve(sub)  # loom evolve serve | start GENES | mutate | rank | mate | undo | commit | sheet
    from ._web import register as register_web

    register_web(sub)  # loom web: the workbench in the browser
    from ._scan import register as register_scan

    register_scan(sub)  # loom scan fit POINTS
    return parser


def _print_error_json(code: str, reason: str, message: str, metadata: dict[str, str]) -> None:
    sys.stderr.write(json.dumps({"error": {"code": code, "reason": reason, "message": message,
                                           "metadata": metadata}}, ensure_ascii=False) + "\n")


def error_code(exc: LoomError) -> str:
    """The canonical (gRPC) code name of ``exc``, as the solver would send it."""
    from loom._status import code_of

    if exc.reason in _CLI_CODES:
        return _CLI_CODES[exc.reason]
    if type(exc) is LoomError and exc.reason != LoomError.reason:
        # An error that came back over the wire as a plain LoomError keeps its reason (PROJECT_INVALID...).
        kinds, found = [LoomError], None
        while kinds and found is None:
            kind = kinds.pop()
            found = kind if kind.reason == exc.reason else None
            kinds.extend(kind.__subclasses__())
        if found is not None:
            return code_of(found.__new__(found)).name
    return code_of(exc).name


def _report(args, exc: LoomError) -> None:  # noqa: ANN001
    """``exc`` on stderr as one line (JSON with --json), with what to do about it."""
    from ._up import explain

    hint, extra = explain(exc, args)
    message = f"{exc.message}; {hint}" if hint else exc.message
    if getattr(args, "json", False):
        _print_error_json(error_code(exc), exc.reason, message, {**exc.metadata, **extra})
    else:
        print(f"loom {args.command}: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _Parser.json_errors = "--json" in argv
    parser = _parser()
    args = parser.parse_args(argv)
    as_json = getattr(args, "json", False)
    from loom import _telemetry

    try:
        _telemetry.configure("loom-cli")  # only if the OTEL_* variables ask for traces: `loom set` is then the root
        return int(args.func(args) or 0)
    except LoomError as exc:
        _report(args, exc)
        return 1
    except KeyboardInterrupt:
        after = "; the solver may still commit what it was sent (see `loom log`)" if args.command == "set" else ""
        if as_json:
            _print_error_json("CANCELLED", "INTERRUPTED", f"interrupted{after}", {})
        else:
            print(f"loom {args.command}: interrupted{after}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug: still one line, unless LOOM_DEBUG asks for the traceback
        if os.environ.get("LOOM_DEBUG"):
            raise
        message = f"unexpected {type(exc).__name__}: {exc} (LOOM_DEBUG=1 shows the traceback)"
        if as_json:
            _print_error_json("INTERNAL", "UNEXPECTED_ERROR", message, {"exception": type(exc).__name__})
        else:
            print(f"loom {args.command}: {message}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
