"""The workbench in a real browser: Debian's Chromium driven by Playwright, WebGL through SwiftShader.

One door project (`loom up`), its evolution service (`loom evolve serve`) and `loom web`, all real processes;
the page is clicked and typed into as a person would, and what it shows is checked against what the solver
and the evolution service say (over gRPC, independently of the page).  Screenshots go to out/web-e2e/.
"""

from __future__ import annotations

import io
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from loom.client import SolverClient
from loom.services.evolution import EvolutionClient

from .conftest import EXAMPLES, ROOT, loom
from .webserver import start_web, stop_web

pytestmark = pytest.mark.integration

CHROMIUM = "/usr/bin/chromium"
#: WebGL without a GPU (SwiftShader through ANGLE), and nothing that reaches out of the machine.
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]
SHOTS = ROOT / "out" / "web-e2e"
#: The evolution page's cell background (style.css: .cell), against which a rendered door is told apart.
CELL_BACKGROUND = np.array([0xE4, 0xE8, 0xEE])


def launch(playwright):  # noqa: ANN001, ANN201
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)


@pytest.fixture(scope="module")
def browser():  # noqa: ANN201
    if not Path(CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed (make chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


@pytest.fixture(scope="module")
def door_web(tmp_path_factory):  # noqa: ANN201
    base = tmp_path_factory.mktemp("door-web")
    run_dir = base / ".loom"
    proc = loom(run_dir, "up", str(EXAMPLES / "door" / "project.yaml"), "--state-dir", str(base / "state"), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    evo = loom(run_dir, "evolve", "serve", "--json")
    assert evo.returncode == 0, evo.stderr
    web = start_web(run_dir)
    solver = SolverClient(info["solver"], timeout=300)
    evolution = EvolutionClient(json.loads((run_dir / "evolution.json").read_text())["address"], timeout=300)
    yield web, solver, evolution
    evolution.close()
    solver.close()
    stop_web(web)
    loom(run_dir, "down")


def shot(page, name: str) -> None:  # noqa: ANN001
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"{name}.png"))


def rendered_fraction(png: bytes, background: np.ndarray) -> float:
    """The share of an image's pixels that differ from ``background`` by more than 24 levels in some channel."""
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    return float((np.abs(pixels - background).max(axis=2) > 24).mean())


def luminance_spread(png: bytes) -> float:
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    return float(pixels.std())


def assert_nine_rendered(page, generation: int) -> list[float]:  # noqa: ANN001
    """Each of the nine cells shows a shaded door: a good share of its pixels are not the background, in more
    than one shade."""
    fractions = []
    for n in range(9):
        cell = page.locator(f'.cell[data-number="{n}"]')
        png = cell.screenshot()
        fraction = rendered_fraction(png, CELL_BACKGROUND)
        assert fraction > 0.02, f"cell {n} of generation {generation} looks blank ({fraction:.3f} drawn)"
        assert luminance_spread(png) > 8, f"cell {n} of generation {generation} is one flat colour"
        fractions.append(fraction)
    return fractions


def wait_renders(page, before: int) -> int:  # noqa: ANN001
    # an attribute selector, not wait_for_function: the page's Content-Security-Policy forbids eval
    page.wait_for_selector(f"body[data-renders='{before + 1}']", timeout=120_000)
    return before + 1


def test_the_project_page_sets_the_b_pillar_and_shows_the_revision_live(browser, door_web):
    web, solver, _ = door_web
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(web.url)
    page.wait_for_selector("body[data-ready='1']")
    head = solver.head()
    page.select_option("#set-path", "form.b_pillar_scale")
    page.fill("#set-value", "1.4")
    page.click("#dry-run")
    page.wait_for_selector("#dry-result tr[data-path='glass.fits_in_door']")
    assert solver.head() == head  # a dry run commits nothing
    assert page.inner_text("#dry-result tr[data-path='glass.fits_in_door'] td.new") == "false"
    page.click("#commit")
    page.wait_for_selector("#committed")
    assert solver.head() == head + 1
    assert page.inner_text("#committed") == f"committed revision {head + 1}"
    page.wait_for_selector(f"body[data-revision='{head + 1}']")
    # every model the propagation reached is marked done in the graph, as its events arrived
    for model in ("form", "glass", "cost", "ergonomics"):
        assert "done" in page.get_attribute(f".node[data-model='{model}']", "class")
    page.select_option("#param-model", "glass")
    assert page.inner_text("#params tr[data-path='glass.fits_in_door'] td.value") == "false"
    assert solver.get(["glass.fits_in_door"])["glass.fits_in_door"] is False
    assert page.locator(f"#log tr[data-revision='{head + 1}']").count() == 1
    # a diff between the two revisions, as the solver computes it
    page.fill("#diff-from", str(head))
    page.fill("#diff-to", str(head + 1))
    page.click("#diff-go")
    page.wait_for_selector("#diff-result tr[data-path='form.b_pillar_scale']")
    shown = page.locator("#diff-result tr[data-path]").count()
    assert shown == len([c for c in solver.diff(head, head + 1) if not hasattr(c.new, "media_type")])
    shot(page, "project")
    assert not errors, errors
    page.close()


def test_the_door_in_3d_with_views_zebra_section_and_an_overlay(browser, door_web):
    web, solver, _ = door_web
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(web.url + "door")
    page.wait_for_selector("body[data-ready='1']")
    background = np.array([0xDF, 0xE3, 0xE9])
    view = page.locator("#door-view")
    shot(page, "door-side")
    for name in ("side", "iso"):
        page.click(f"[data-view='{name}']")
        drawn = rendered_fraction(view.screenshot(), background)
        assert drawn > 0.01, f"the door's {name} view looks blank ({drawn:.3f})"
    shot(page, "door-iso")
    page.uncheck("#glass")
    page.click("[data-view='iso']")
    before = rendered_fraction(view.screenshot(), background)
    page.check("#section")
    page.select_option("#section-axis", "x")
    page.fill("#section-at", "0.3")
    page.dispatch_event("#section-at", "input")
    cut = rendered_fraction(view.screenshot(), background)
    assert cut < before * 0.9, (before, cut)  # a part of the door is cut away
    page.uncheck("#section")
    page.dispatch_event("#section", "input")
    first = min(r.revision for r in solver.log())
    page.select_option("#rev-b", str(first))
    page.wait_for_selector(f"body[data-overlay='{first}']")
    shot(page, "door-overlay")
    note = page.inner_text("#glass-note")
    assert "glass" in note
    # zebra stripes: reflection lines, black and white bands over the surface (they need the mesh's normals)
    page.select_option("#rev-b", "")
    page.check("#zebra")
    page.click("[data-view='iso']")
    zebra = np.asarray(Image.open(io.BytesIO(view.screenshot())).convert("L"), dtype=int)
    shot(page, "door-zebra")
    assert not errors, errors
    page.close()
    assert glb_has_normals(solver.get(["form.mesh_glb"], blob_data=True)["form.mesh_glb"].data)
    dark, bright = (zebra < 60).mean(), (zebra > 200).mean()
    assert dark > 0.01 and bright > 0.01, (dark, bright)


def glb_has_normals(glb: bytes) -> bool:
    """Whether every primitive of a binary glTF has normals: read from its JSON chunk (glTF 2.0, section 4.4)."""
    import struct

    length, kind = struct.unpack_from("<II", glb, 12)
    assert kind == 0x4E4F534A  # "JSON"
    doc = json.loads(glb[20:20 + length])
    return all("NORMAL" in p["attributes"] for m in doc.get("meshes", []) for p in m["primitives"])


def test_evolution_by_clicking_rank_mate_undo_commit(browser, door_web):
    web, solver, evolution = door_web
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(web.url + "evolution")
    page.wait_for_selector("body[data-ready='1']")
    renders = int(page.evaluate("Number(document.body.dataset.renders || 0)"))
    page.click("#start")
    renders = wait_renders(page, renders)
    session = evolution.sessions()[-1].session_id
    assert page.evaluate("document.body.dataset.rendered") == "0:9"
    assert_nine_rendered(page, 0)
    # verdict badges, once checked, are coloured as the service's verdicts say
    page.wait_for_selector("body[data-checked='0']", timeout=300_000)
    checked = evolution.generation(session, 0)
    for v in [checked.origin, *checked.variants]:
        cell = page.locator(f".cell[data-number='{v.number}']")
        assert cell.get_attribute("data-verdict") == ("ok" if v.verdict.ok else "broken")
        if v.verdict.error:  # the dry run failed (a model raised): one red badge, the message on hover
            assert cell.locator(".badge.fail").get_attribute("title") == v.verdict.error
            continue
        fits = next(p for p in v.verdict.values if p.path == "glass.fits_in_door")
        badge = cell.locator(".badge[data-path='glass.fits_in_door']")
        assert ("pass" if fits.value.boolean else "fail") in badge.get_attribute("class")
    shot(page, "evolution-0")
    # rank: 3 liked a lot (++), 5 disliked (−), then steer with Enter
    page.click(".cell[data-number='3']")
    page.keyboard.press("=")
    page.click(".cell[data-number='5']")
    page.keyboard.press("-")
    page.keyboard.press("Enter")
    renders = wait_renders(page, renders)
    g1 = evolution.generation(session)
    assert g1.number == 1 and [(r.number, r.weight) for r in g1.settings.ranks] == [(3, 1.0), (5, -0.5)]
    assert_nine_rendered(page, 1)
    shot(page, "evolution-1-steered")
    # mate two: click one, shift-click another, Mate
    page.click(".cell[data-number='2']")
    page.click(".cell[data-number='6']", modifiers=["Shift"])
    page.click("#mate")
    renders = wait_renders(page, renders)
    g2 = evolution.generation(session)
    assert g2.number == 2 and list(g2.settings.parents) == ["1.2", "1.6"]
    assert page.evaluate("document.body.dataset.rendered") == "2:9"
    # undo: back to generation 1
    page.click("#undo")
    renders = wait_renders(page, renders)
    assert evolution.session(session).session.head_generation == 1
    assert page.evaluate("document.body.dataset.rendered") == "1:9"
    # commit a variant of generation 1 (4 first): one revision, whose values are the variant's genes.  The
    # session's seed is random, and a variant whose numbers pass may still not build as a solid (issue 12's
    # note): its commit then fails cleanly, naming the model, and commits nothing; the next variant is tried.
    head = solver.head()
    seed = evolution.session(session).session.seed
    refused = []
    for number in (4, 1, 2, 3, 5, 6, 7, 8):
        shown = page.locator("#messages .msg.error").count()
        page.click(f".cell[data-number='{number}']")
        page.click("#commit")
        try:
            page.wait_for_function("([committed, shown]) => document.body.dataset.committed === committed || "
                                   "document.querySelectorAll('#messages .msg.error').length > shown",
                                   arg=[str(head + 1), shown], timeout=120_000)
        except Exception as exc:  # noqa: BLE001 - neither a revision nor an error: say what the page showed
            raise AssertionError(f"seed {seed}, variant 1.{number}: no commit and no error within 120 s; the page "
                                 f"says {page.locator('#messages .msg').all_inner_texts()}") from exc
        if page.evaluate("document.body.dataset.committed") == str(head + 1):
            break
        message = page.locator("#messages .msg.error").first.inner_text()
        assert solver.head() == head, f"variant 1.{number}'s failed commit committed something: {message}"
        assert re.search(r"\b(form|glass|cost|ergonomics)\b", message), f"seed {seed}, 1.{number}: {message}"
        refused.append(f"1.{number}: {message}")
    else:
        raise AssertionError(f"seed {seed}: no variant of generation 1 committed: {refused}")
    assert solver.head() == head + 1
    variant = evolution.generation(session, 1).variants[number - 1]
    assert variant.committed_revision == head + 1
    scale = solver.get(["form.b_pillar_scale"])["form.b_pillar_scale"]
    genes = [g.path for g in evolution.session(session).session.spec.genes]
    assert scale == pytest.approx(variant.genes[genes.index("form.b_pillar_scale")])
    # export the selected variant (the committed one, still selected) as a printable STL at 1:10: a download
    page.check("#export-printable")
    page.select_option("#export-scale", "1:10")
    with page.expect_download(timeout=300_000) as download:
        page.click("#export-stl")
    assert download.value.suggested_filename == f"variant-1.{number}.stl"
    import trimesh

    solid = trimesh.load(download.value.path(), file_type="stl")
    assert solid.is_watertight and solid.volume > 0
    assert solver.head() == head + 1  # nothing committed by the export
    # the lineage: a thumbnail per generation; clicking generation 0 branches from it
    page.wait_for_selector("#lineage .lnode[data-generation='2']")
    page.click("#lineage .lnode[data-generation='0']")
    renders = wait_renders(page, renders)
    assert evolution.session(session).session.head_generation == 0
    shot(page, "evolution-lineage")
    assert not errors, errors
    assert len(refused) < 3, f"seed {seed}: {len(refused)} variants of generation 1 could not be committed: {refused}"
    page.close()


if os.environ.get("LOOM_WEB_SHOTS"):  # pragma: no cover - where the demo wants its pictures
    SHOTS = Path(os.environ["LOOM_WEB_SHOTS"])
