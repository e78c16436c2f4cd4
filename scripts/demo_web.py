"""The demo's web step: `loom evolve serve` and `loom web` against the running door project, screenshots of its
three pages in Debian's Chromium (out/demo/web_*.png), and the address printed for a person to open.

Called by scripts/demo.py once the scenario has run; with --keep the web server stays up with the project.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]


def start_web(root: Path, *, keep: bool) -> tuple[subprocess.Popen, str]:
    """`loom web` on any free port: its process and address (once it listens)."""
    proc = subprocess.Popen([sys.executable, "-m", "loom", "web", "--port", "0"], cwd=root, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=keep)
    assert proc.stdout is not None
    for line in proc.stdout:
        m = re.match(r"^loom web: serving .* at (\S+) ", line)
        if m:
            if keep:  # nobody reads its output any more; it would block on a full pipe
                proc.stdout.close()
            return proc, m.group(1)
    proc.wait()
    raise SystemExit(f"demo: `loom web` exited with code {proc.returncode}")


def screenshots(url: str, out: Path) -> list[Path]:
    """The project page, the door in 3-D and one generation of evolution, at 1280 x 800."""
    from playwright.sync_api import sync_playwright

    shots = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        for path, name, steps in (("", "web_project.png", ()), ("door", "web_door.png", ("[data-view='iso']",)),
                                  ("evolution", "web_evolution.png", ("#start",))):
            page.goto(url + path)
            page.wait_for_selector("body[data-ready]", timeout=60_000)
            for selector in steps:
                page.click(selector)
            if path == "evolution":
                page.wait_for_selector("body[data-rendered$=':9']", timeout=120_000)
                page.wait_for_selector("body[data-checked]", timeout=300_000)
            shots.append(out / name)
            page.screenshot(path=str(shots[-1]))
        browser.close()
    return shots


def run(root: Path, out: Path, *, keep: bool, console) -> str:  # noqa: ANN001
    """The web step; returns the address."""
    subprocess.run([sys.executable, "-m", "loom", "evolve", "serve"], cwd=root, check=True)
    proc, url = start_web(root, keep=keep)
    try:
        if Path(CHROMIUM).exists():
            screenshots(url, out)
        else:
            console.print("no /usr/bin/chromium (make chromium): no screenshots of the web pages")
    finally:
        if not keep:
            proc.terminate()
            proc.wait(timeout=30)
            if proc.stdout is not None:
                proc.stdout.close()
    return url
