"""`loom web` as a user starts it, for the web tests: a real process, reached over real HTTP on loopback."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .conftest import cli_env

READY = re.compile(r"^loom web: serving .* at (https?://\S+/) ")


@dataclass
class Web:
    """A running `loom web`: its URL and the page's CSRF token."""

    proc: subprocess.Popen
    url: str
    csrf: str = ""
    lines: list[str] = field(default_factory=list)

    def request(self, method: str, path: str, body: Any = None, *, headers: dict[str, str] | None = None,  # noqa: ANN401
                raw: bytes | None = None) -> tuple[int, dict[str, str], bytes]:
        """(status, headers, body) of one request; no exception for an HTTP error status."""
        data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
        req = urllib.request.Request(self.url.rstrip("/") + path, data=data, method=method, headers=headers or {})
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return r.status, dict(r.headers), r.read()
        except urllib.error.HTTPError as exc:
            return exc.code, dict(exc.headers), exc.read()

    def get(self, path: str) -> Any:  # noqa: ANN401
        status, _, data = self.request("GET", path)
        assert status == 200, (status, data[:500])
        return json.loads(data)

    def post(self, path: str, body: Any, *, expect: int = 200) -> Any:  # noqa: ANN401
        status, _, data = self.request("POST", path, body, headers={
            "Content-Type": "application/json", "X-Loom-CSRF": self.csrf, "Origin": self.url.rstrip("/")})
        assert status == expect, (status, data[:800])
        return json.loads(data)

    def events(self) -> Iterator[tuple[str, dict[str, Any]]]:
        """The server-sent events, as (event, data), for as long as the caller iterates."""
        r = urllib.request.urlopen(self.url.rstrip("/") + "/api/events", timeout=300)
        kind, data = "", []
        try:
            for raw in r:
                line = raw.decode().rstrip("\n")
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: "):
                    data.append(line[6:])
                elif line == "" and kind:
                    yield kind, json.loads("".join(data))
                    kind, data = "", []
        finally:
            r.close()


def start_web(run_dir: Path, *args: str, env: dict[str, str] | None = None) -> Web:
    """`loom web --port 0 ARGS` for the project of ``run_dir`` (``env``: variables to add, e.g. LOOM_TOKEN);
    returns once it prints its address."""
    proc = subprocess.Popen([sys.executable, "-m", "loom", "web", "--port", "0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**cli_env(run_dir), **(env or {})},
                            cwd=run_dir.parent)
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:  # the readiness line, or the process's end
        lines.append(line)
        m = READY.match(line)
        if m:
            web = Web(proc, m.group(1), lines=lines)
            threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()
            status, _, page = web.request("GET", "/")
            assert status == 200, page
            web.csrf = re.search(rb'name="loom-csrf" content="([^"]+)"', page).group(1).decode()
            return web
    proc.wait()
    raise AssertionError(f"loom web exited {proc.returncode}: {''.join(lines)}")


def stop_web(web: Web) -> None:
    web.proc.terminate()
    try:
        web.proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        web.proc.kill()
        web.proc.wait()
    if web.proc.stdout is not None:
        web.proc.stdout.close()
