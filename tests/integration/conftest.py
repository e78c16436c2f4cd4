"""Integration fixtures: real projects started with `loom up`, real gRPC on loopback."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from loom.client import SolverClient

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
EXAMPLES = ROOT / "examples"
PROJECTS = HERE / "projects"
TOOLS = ROOT / ".tools" / "bin"


def cli_env(run_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "LOOM_SOLVER"}
    env["LOOM_RUN_DIR"] = str(run_dir)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(HERE), env.get("PYTHONPATH", "")]))
    return env


def loom(run_dir: Path, *args: str, check: bool = False, timeout: float = 300,
         env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run the `loom` command as a user would (``env``: variables to add); returns the finished process."""
    proc = subprocess.run([sys.executable, "-m", "loom", *args], capture_output=True, text=True,
                          env={**cli_env(run_dir), **(env or {})}, timeout=timeout, cwd=run_dir.parent)
    if check and proc.returncode != 0:
        raise AssertionError(f"loom {' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return proc


@dataclass
class Running:
    run_dir: Path
    state_dir: Path
    info: dict
    client: SolverClient

    @property
    def solver(self) -> str:
        return self.info["solver"]

    def loom(self, *args: str, **kw) -> subprocess.CompletedProcess[str]:
        return loom(self.run_dir, *args, **kw)

    def pid(self, name: str) -> int:
        data = json.loads((self.run_dir / "up.json").read_text())
        return next(c["pid"] for c in data["children"] if c["name"] == name)

    def address(self, name: str) -> str:
        data = json.loads((self.run_dir / "up.json").read_text())
        return next(c["address"] for c in data["children"] if c["name"] == name)


@pytest.fixture
def up(tmp_path: Path) -> Iterator:
    """``up(project_file)`` starts the project in its own run and state folders; all stop at teardown."""
    started: list[Running] = []

    def start(project: Path | str, name: str = "run") -> Running:
        run_dir = tmp_path / name / ".loom"
        state_dir = tmp_path / name / "state"
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        proc = loom(run_dir, "up", str(project), "--state-dir", str(state_dir), "--json")
        if proc.returncode != 0:
            raise AssertionError(f"loom up {project} failed: {proc.stderr}\n{_logs(run_dir)}")
        info = json.loads(proc.stdout)
        running = Running(run_dir, state_dir, info, SolverClient(info["solver"]))
        started.append(running)
        return running

    yield start
    for running in started:
        running.client.close()
        loom(running.run_dir, "down")


def _logs(run_dir: Path) -> str:
    out = []
    for log in sorted(run_dir.glob("**/*.log")):
        out.append(f"--- {log.name}\n{log.read_text(errors='replace')[-2000:]}")
    return "\n".join(out)


def tool(name: str) -> str:
    """A stock tool (grpcurl, grpc-health-probe) from `make tools` or PATH; skip if absent."""
    path = TOOLS / name
    if path.exists():
        return str(path)
    found = shutil.which(name)
    if found is None:
        pytest.skip(f"{name} is not installed (make tools)")
    return found
