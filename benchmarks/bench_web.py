"""Benchmark: from the click that asks for a new generation to nine rendered variants in the page.

Run: ``.venv/bin/python benchmarks/bench_web.py [--rounds N]``

Starts the door project (``loom up``), its evolution service (``loom evolve serve``) and
``loom web`` with the shipped gene spec less its bone gene (the styling handles and free lattice
genes: the lattice only), all on loopback, and
drives the evolution page in Debian's Chromium (Playwright, WebGL by SwiftShader), at 1280 × 800.

- click → nine rendered: the page's own clock from the Mutate button's click handler to
  the first frame drawn with the nine new meshes (MutateGeneration, ExpressVariants of
  nine GLBs in one response, nine GLTFLoader parses, one frame of nine viewports).
  After each, the round waits for the generation's verdicts (CheckVariants, which the page
  asks for once the meshes are drawn), so no dry run overlaps the next click.  Goal ≤ 300 ms.
- Floors, measured in the same page in the same rounds: a JSON round trip of the page to
  `loom web` and on to the evolution service (`GET .../generations/G`), and one frame of
  the nine viewports with the meshes already loaded.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time

import yaml

from _common import PYTHON, ROOT, Children, fmt_spread, median

GENES = ROOT / "examples" / "door" / "genes.yaml"
PROJECT = ROOT / "examples" / "door" / "project.yaml"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]


def lattice_only() -> str:
    data = yaml.safe_load(GENES.read_text())
    data["genes"] = [g for g in data["genes"] if not str(g.get("path", "")).startswith("form.b_pillar_scale")]
    data["name"] = "door-lattice-only"
    return yaml.safe_dump(data)


FLOOR_JS = """async () => {
  const sid = window.loomEvo.session(); const g = Number(document.body.dataset.rendered.split(':')[0]);
  const t0 = performance.now();
  await (await fetch(`/api/evolution/sessions/${sid}/generations/${g}`)).json();
  const t1 = performance.now();
  window.loomEvo.draw();
  await new Promise((r) => requestAnimationFrame(r));
  return [t1 - t0, performance.now() - t1];
}"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=15, help="generations asked for and timed")
    parser.add_argument("--quick", action="store_true", help="3 rounds: a smoke run")
    args = parser.parse_args()
    if args.quick:
        args.rounds = 3
    from playwright.sync_api import sync_playwright

    children = Children()
    run_dir = children.dir / ".loom"
    env = children.env() | {"LOOM_RUN_DIR": str(run_dir)}
    genes = children.dir / "lattice.yaml"
    genes.write_text(lattice_only())

    def loom(*argv: str) -> str:
        proc = subprocess.run([PYTHON, "-m", "loom", *argv], capture_output=True, text=True, env=env,
                              cwd=str(children.dir))
        if proc.returncode != 0:
            sys.exit(f"bench_web: loom {' '.join(argv)} failed: {proc.stderr}")
        return proc.stdout

    loom("up", str(PROJECT), "--state-dir", str(children.dir / "state"), "--json")
    web = None
    try:
        loom("evolve", "serve", "--json")
        web = subprocess.Popen([PYTHON, "-m", "loom", "web", "--port", "0", "--genes", str(genes)],
                               stdout=subprocess.PIPE, text=True, env=env, cwd=str(children.dir))
        url = ""
        for line in web.stdout:  # the readiness line
            m = re.match(r"^loom web: serving .* at (\S+) ", line)
            if m:
                url = m.group(1)
                break
        if not url:
            sys.exit("bench_web: loom web did not start")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url + "evolution")
            page.wait_for_selector("body[data-ready='1']")
            renders = 0

            def click(selector: str) -> None:
                nonlocal renders
                page.click(selector)
                renders += 1  # an attribute selector: the page's Content-Security-Policy forbids eval
                page.wait_for_selector(f"body[data-renders='{renders}']", timeout=120_000)
                g = page.evaluate("document.body.dataset.rendered").split(":")[0]
                page.wait_for_selector(f"body[data-checked='{g}']", timeout=300_000)  # verdicts in, machine idle

            click("#start")
            for _ in range(2):  # warm: shader programs, the evolution service's caches, the glass model
                click("#mutate")
            page.evaluate("window.loomEvo.timings = []")
            round_trips, frames = [], []
            for _ in range(args.rounds):
                click("#mutate")
                rt, frame = page.evaluate(FLOOR_JS)
                round_trips.append(rt / 1e3)
                frames.append(frame / 1e3)
            timings = [t["ms"] / 1e3 for t in page.evaluate("window.loomEvo.timings")]
            assert page.evaluate("document.body.dataset.rendered").endswith(":9")
            browser.close()
        print(f"floors: page → loom web → evolution service JSON round trip {median(round_trips) * 1e3:.1f} ms "
              f"({fmt_spread(round_trips)}); one frame of nine viewports {median(frames) * 1e3:.1f} ms "
              f"({fmt_spread(frames)})")
        print(f"{'case':58s} {'median':>10s} {'spread (ms)':>22s} {'x RTT':>7s}")
        label = f"click → 9 rendered, lattice only ({len(yaml.safe_load(genes.read_text())['genes'])} genes)"
        print(f"{label:58s} {median(timings) * 1e3:8.1f} ms "
              f"{fmt_spread(timings):>22s} {median(timings) / median(round_trips):7.1f}")
        print(json.dumps({"rounds": len(timings), "median_ms": round(median(timings) * 1e3, 1), "goal_ms": 300}))
    finally:
        if web is not None:
            web.terminate()
            web.wait(timeout=30)
            web.stdout.close()
        subprocess.run([PYTHON, "-m", "loom", "down"], capture_output=True, env=env, cwd=str(children.dir))
        children.stop()


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"({time.perf_counter() - t0:.0f} s)")
