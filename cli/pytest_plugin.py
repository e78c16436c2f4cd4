"""Loom scenarios as tests of your own suite: a pytest plugin (registered as the ``loom`` entry point).

    pytest --loom-solver 127.0.0.1:50051      # against that solver
    pytest                                     # against the project `loom up` runs (the run folder, .loom/)

Every file under the rootdir that matches a pattern of the ``loom_scenarios`` ini
option (default ``scenarios/*.yaml``) is collected, and each of its steps is one
test item.  Exported journals (``loom export -o scenarios/recorded.yaml``) are
scenarios too, so a recorded session becomes a regression test.

Before the first step of a file, the scenario is checked whole against the project
(a bad one fails every item naming file:line, and commits nothing), then every free
input is reverted to ``--loom-from`` (default ``defaults``) as one revision, so that
each run of the suite starts from the same state.  The steps run in order; selecting
one item runs the steps before it too.  A failed expectation reads
"file:line: path: expected X vs got Y".
"""

from __future__ import annotations

import argparse
import os
from fnmatch import fnmatch
from pathlib import Path
from typing import Any

import pytest

DEFAULT_PATTERNS = ["scenarios/*.yaml"]


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("loom", "Loom scenarios (the loom plugin)")
    group.addoption("--loom-solver", default="", metavar="HOST:PORT",
                    help="the solver to run scenarios against (env LOOM_SOLVER; default: the project `loom up` runs "
                         "in the run folder)")
    group.addoption("--loom-run-dir", default="", metavar="DIR",
                    help="the run folder of `loom up` (env LOOM_RUN_DIR; default: .loom in the rootdir)")
    group.addoption("--loom-from", default="defaults", metavar="defaults|head|N",
                    help="where each scenario file starts: every free input reverted to the defaults (the default) "
                         "or to revision N first, as one revision; or the head as it is")
    group.addoption("--loom-author", default="pytest", help="the author of the revisions the scenarios commit")
    parser.addini("loom_scenarios", type="linelist", default=DEFAULT_PATTERNS,
                  help="patterns, relative to the rootdir, of the scenario files to collect (default scenarios/*.yaml)")


def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> pytest.Collector | None:
    if file_path.suffix not in (".yaml", ".yml"):
        return None
    config = parent.config
    try:
        relative = file_path.relative_to(config.rootpath).as_posix()
    except ValueError:
        return None
    if any(fnmatch(relative, pattern) for pattern in config.getini("loom_scenarios")):
        return ScenarioFile.from_parent(parent, path=file_path)
    return None


def _where(config: pytest.Config) -> argparse.Namespace:
    """The solver and run folder as the CLI's own lookup (loom.cli._up) reads them."""
    run_dir = config.getoption("loom_run_dir") or os.environ.get("LOOM_RUN_DIR") or str(config.rootpath / ".loom")
    return argparse.Namespace(solver=config.getoption("loom_solver"), run_dir=run_dir)


class StepFailed(Exception):
    """A step whose expectations did not hold or whose propagation failed (the result says which)."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


class ScenarioFile(pytest.File):
    """A scenario file: one item per step, sharing one run of the scenario."""

    def collect(self):  # noqa: ANN201
        from loom.scenario import load_scenario

        self.scenario = load_scenario(self.path)
        self._runner: Any = None
        self._client: Any = None
        self._setup_error: BaseException | None = None
        for index, step in enumerate(self.scenario.steps, 1):
            yield StepItem.from_parent(self, name=f"step {index}: {step.name}".replace("::", ": "), index=index)

    def runner(self):  # noqa: ANN201
        """The scenario's run, checked against the project and started where --loom-from says; once per file."""
        if self._setup_error is not None:
            raise self._setup_error
        if self._runner is None:
            from loom._exceptions import LoomError
            from loom.scenario import Runner, start_revision

            from ._up import solver_client

            config = self.config
            start = config.getoption("loom_from")
            try:
                start_revision(start)
                self._client = solver_client(_where(config))  # LOOM_TOKEN and the CA of a secured project too
                runner = Runner(self.scenario, self._client, author=config.getoption("loom_author"),
                                start=start if start in ("head", "defaults") else int(start))
                runner.prepare()
            except LoomError as exc:
                self._setup_error = exc
                raise
            self._runner = runner
        return self._runner

    def teardown(self) -> None:
        if getattr(self, "_client", None) is not None:
            self._client.close()
            self._client = None

    def repr_failure(self, excinfo):  # noqa: ANN001, ANN201
        from loom._exceptions import LoomError

        if isinstance(excinfo.value, LoomError):
            return excinfo.value.message
        return super().repr_failure(excinfo)


class StepItem(pytest.Item):
    """One step of a scenario: its change set propagated, its expectations checked."""

    def __init__(self, *, index: int, **kw: Any) -> None:
        super().__init__(**kw)
        self.index = index
        self.step = self.parent.scenario.steps[index - 1]

    def _shown(self) -> str:
        try:
            return self.path.relative_to(self.config.rootpath).as_posix()
        except ValueError:
            return str(self.path)

    def runtest(self) -> None:
        from ._up import explain

        result = self.parent.runner().step(self.index)
        if result.passed:
            return
        lines = []  # the first line is what pytest's short summary shows
        if result.error:
            hint, _ = explain(result.exception, _where(self.config)) if result.exception is not None else ("", {})
            lines.append(f"{self._shown()}:{self.step.line}: the step failed: {result.error}"
                         + (f"; {hint}" if hint else ""))
        line_of = {e.path: e.line for e in self.step.expectations}
        for failure in result.failures:
            path = failure.split(": ", 1)[0]
            lines.append(f"{self._shown()}:{line_of.get(path, self.step.line)}: {failure}")
        lines.append(f"({self.name}, at {self._shown()}:{self.step.line}; revision {result.revision})")
        raise StepFailed(lines)

    def repr_failure(self, excinfo, style=None):  # noqa: ANN001, ANN201
        from loom._exceptions import LoomError

        if isinstance(excinfo.value, StepFailed):
            return "\n".join(excinfo.value.lines)
        if isinstance(excinfo.value, LoomError):
            return f"{self.name} ({self._shown()}:{self.step.line}) did not run: {excinfo.value.message}"
        return super().repr_failure(excinfo)

    def reportinfo(self):  # noqa: ANN201
        return self.path, self.step.line - 1, self.name
