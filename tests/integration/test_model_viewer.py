"""Loom's GLBs in Google's ``<model-viewer>``, as a designer would drop them into a page: no adjustment.

A tiny page served from 127.0.0.1 (Python's http.server; nothing else is reachable, and the test fails if the
page asks for anything else) holds ``<model-viewer src=...>`` with model-viewer's own self-contained bundle
(npm ``@google/model-viewer``, pinned in tools/gltf-validator/package-lock.json, installed by
``make gltf-validator``), no attribute but ``src``: its default camera, lights and tone mapping (only its
loading bar, which fades out at the top after the load, is left out through its ``progress-bar`` slot).  Debian's
Chromium, launched as tests/integration/test_web_e2e.py launches it (WebGL through SwiftShader), opens it; the
test waits for model-viewer's ``load`` event and then checks a screenshot of the element:

- the door is drawn: a good share of the pixels differ from the page's white background;
- lit, not black: the drawn pixels' mean luminance is near the paint's own (sRGB #546b8c, luminance 104), with
  shading across the curved skin, and blue over red as the paint is;
- upright and as tall as wide: the drawn bounding box's height / width is the door's 1.2 m / 1.1 m within the
  tolerance worked out at :data:`ASPECT_TOLERANCE`;
- where model-viewer's camera puts it: the silhouette of the GLB's own triangles (read back with
  tests/unit/gltf_check.py) projected with the camera model-viewer reports (its orbit, target and field of
  view) covers the same pixels as the drawing: intersection over union above 0.97 (a one-pixel band round
  the outline, where antialiasing blends into the background, is about 1.5 % of the door's 80,000 pixels).

The GLBs: the door project's form model (its options from examples/door/project.yaml) and a variant of an
evolution session of examples/door/genes.yaml (what the evolution service's ExpressVariants sends), both by
models/form/_gltf.py.  Screenshots go to the test's tmp dir and, if LOOM_SHOTS is set, there too.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image, ImageDraw

from loom.models.form import DoorForm
from loom.models.form import _gltf, _shapes

from ..unit.gltf_check import DoorNetwork, mesh_of
from .conftest import EXAMPLES, ROOT
from .test_web_e2e import browser  # noqa: F401 - the same Chromium, launched with the same flags

pytestmark = pytest.mark.integration

BUNDLE = ROOT / "tools" / "gltf-validator" / "node_modules" / "@google" / "model-viewer" / "dist" / "model-viewer.min.js"
GLB = "model/gltf-binary"
SIZE = 480  # the element's width and height in CSS pixels (device scale 1)
WHITE = np.array([255, 255, 255])

#: The drawn door's bounding box, height over width, against the bbox's 1.2 m / 1.1 m.  model-viewer's default
#: camera looks from the front (+Z, theta 0) but from 15° above the horizon (phi 75°): the height shrinks to
#: cos 15° = 0.966 of it (-3.4 %) and the door's depth (less than 0.25 m along Z, test_glb.py) adds at most
#: 0.25 m * sin 15° / 1.2 m = +5.4 %; perspective, at a camera distance of at least the framing radius
#: (about 2.4 m for a 30° field of view), enlarges the nearer parts by at most 0.25 / 2.4 = 10 % against the
#: farther, which can tilt the ratio either way by about half of that.  So 1.2 / 1.1 = 1.09 within +-12 %:
#: a lying door (Z up, as the writer once wrote it) is 0.2 / 1.1 tall, and one turned on its side 1.1 / 1.2.
ASPECT_TOLERANCE = 0.12

PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>model-viewer</title>
<script type="module" src="/model-viewer.min.js"></script>
<style>html, body {{ margin: 0; background: #fff; }}
model-viewer {{ width: {size}px; height: {size}px; display: block; background-color: #fff; }}</style>
</head><body>
<model-viewer id="mv" src="/{name}.glb" alt="{name}"><div slot="progress-bar"></div></model-viewer>
<script>
  // before model-viewer's module runs (modules are deferred), so no event is missed
  const mv = document.getElementById("mv");
  mv.addEventListener("load", () => {{ document.body.dataset.loaded = "1"; }});
  mv.addEventListener("error", (e) => {{ document.body.dataset.error = JSON.stringify(e.detail && e.detail.type); }});
</script>
</body></html>
"""


@pytest.fixture(scope="module")
def glbs(tmp_path_factory) -> dict[str, bytes]:  # noqa: ANN001
    """The door's GLB (the door project's form options) and variant 1.3's (generation 1 of a genes.yaml session)."""
    from loom.models.evolution import Workbench, spec_from_dict
    from loom.services.evolution import SqliteSessionStore

    options = yaml.safe_load((EXAMPLES / "door" / "project.yaml").read_text())["models"]["form"].get("options", {})
    form = DoorForm(**options)
    out = {"door": form.evaluate_outputs({}, ["mesh_glb"])["mesh_glb"].data}
    folder = tmp_path_factory.mktemp("evolution")
    store = SqliteSessionStore.in_folder(folder)
    try:
        bench = Workbench(DoorNetwork(form), store, scratch_dir=folder)
        data = yaml.safe_load((EXAMPLES / "door" / "genes.yaml").read_text())
        # the form alone: the verdicts and constraints need the glass, cost and ergonomics models
        data = {k: v for k, v in data.items() if k not in ("verdicts", "constraints", "on_violation", "max_resamples")}
        session = bench.start(spec_from_dict(data, who="genes.yaml"), seed=3, rate=1.0)
        bench.mutate(session.id)
        _, phenotypes = bench.express(session.id, 1, media_types=[GLB])
        (blob,) = next(p for p in phenotypes if p.variant.id == "1.3").artifacts
        out["variant"] = blob.data
        # the control: the door as the writer once wrote it, the model's Z up left as glTF's Z (lying on its back)
        m = mesh_of(out["door"])
        out["lying"] = _gltf.glb(m["positions"], m["triangles"], name="door")  # glb() rotates: G is its own inverse
    finally:
        store.close()
    return out


@pytest.fixture(scope="module")
def site(glbs):  # noqa: ANN001, ANN201
    """The page, model-viewer's bundle and the GLBs from 127.0.0.1, a fixed table of paths (nothing from disk by
    a requested name)."""
    if not BUNDLE.is_file():
        pytest.fail("npm @google/model-viewer of tools/gltf-validator is not installed: run `make gltf-validator`")
    files = {"/model-viewer.min.js": ("text/javascript", BUNDLE.read_bytes())}
    for name, data in glbs.items():
        files[f"/{name}.html"] = ("text/html; charset=utf-8", PAGE.format(size=SIZE, name=name).encode())
        files[f"/{name}.glb"] = (GLB, data)

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            kind, body = files.get(self.path, ("text/plain", b""))
            self.send_response(200 if body else 404)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args) -> None:  # noqa: ANN002 - quiet
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()
    thread.join()


def _save(png: bytes, name: str, tmp_path: Path) -> None:
    (tmp_path / f"{name}.png").write_bytes(png)
    if os.environ.get("LOOM_SHOTS"):
        shots = Path(os.environ["LOOM_SHOTS"])
        shots.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(tmp_path / f"{name}.png", shots / f"model-viewer-{name}.png")


def _show(chromium, site: str, name: str):  # noqa: ANN001, ANN202
    """Open the page of GLB ``name``, wait for model-viewer's load event; (screenshot PNG, camera as it reports)."""
    page = chromium.new_page(viewport={"width": SIZE + 40, "height": SIZE + 40}, device_scale_factor=1)
    errors: list[str] = []
    outside: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)

    def only_loopback(route) -> None:  # noqa: ANN001
        if route.request.url.startswith(site + "/"):
            route.continue_()
        else:  # a CDN, a decoder, an environment map: nothing may come from outside
            outside.append(route.request.url)
            route.abort()

    page.route("**/*", only_loopback)
    page.goto(f"{site}/{name}.html")
    page.wait_for_selector("body[data-loaded='1'], body[data-error]", timeout=120_000)
    assert page.get_attribute("body", "data-error") is None, page.get_attribute("body", "data-error")
    # the load event comes once the scene holds the model; the frame drawn with it is the next one
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
    camera = page.evaluate("""() => {
        const mv = document.getElementById("mv"), o = mv.getCameraOrbit(), t = mv.getCameraTarget();
        return {theta: o.theta, phi: o.phi, radius: o.radius, target: [t.x, t.y, t.z], fov: mv.getFieldOfView(),
                loaded: mv.loaded, width: mv.clientWidth, height: mv.clientHeight};
    }""")
    png = page.locator("#mv").screenshot()
    page.close()
    assert not errors, errors
    assert not outside, outside
    assert camera["loaded"] is True and (camera["width"], camera["height"]) == (SIZE, SIZE)
    return png, camera


def _silhouette(data: bytes, camera: dict, size: int) -> np.ndarray:
    """The pixels the GLB's triangles cover, projected with model-viewer's camera (three.js's PerspectiveCamera
    at the orbit's spherical position about the target, looking at it, +Y up; its field of view vertical)."""
    m = mesh_of(data)
    theta, phi, radius = camera["theta"], camera["phi"], camera["radius"]
    target = np.asarray(camera["target"])
    back = np.array([math.sin(phi) * math.sin(theta), math.cos(phi), math.sin(phi) * math.cos(theta)])
    eye = target + radius * back
    right = np.cross([0.0, 1.0, 0.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    rel = m["positions"] - eye
    depth = -(rel @ back)  # along the view direction
    assert (depth > 0).all()  # the whole door in front of the camera
    focal = (size / 2) / math.tan(math.radians(camera["fov"]) / 2)
    x = size / 2 + focal * (rel @ right) / depth
    y = size / 2 - focal * (rel @ up) / depth
    image = Image.new("L", (size, size), 0)
    draw = ImageDraw.Draw(image)
    for tri in m["triangles"]:
        draw.polygon([(x[i], y[i]) for i in tri], fill=255)
    return np.asarray(image) > 0


def _check(png: bytes, data: bytes, camera: dict, *, height: float, length: float) -> dict[str, float]:
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    assert pixels.shape == (SIZE, SIZE, 3)
    drawn = np.abs(pixels - WHITE).max(axis=2) > 24
    share = float(drawn.mean())
    assert share > 0.05, f"the door looks blank: {share:.3f} of the pixels drawn"
    # lit, not black: Rec. 709 luminance of the drawn pixels (sRGB levels), against the paint's own 104
    luma = pixels[drawn] @ np.array([0.2126, 0.7152, 0.0722])
    assert luma.mean() > 40, f"the door is drawn nearly black: mean luminance {luma.mean():.1f}"
    assert luma.std() > 4, f"the door is one flat colour: luminance spread {luma.std():.1f}"
    red, _, blue = pixels[drawn].mean(axis=0)
    assert blue > red + 10, (red, blue)  # the paint's base colour (0.089, 0.147, 0.263): blue over red
    # upright: the drawn bounding box is about as tall as the door is long
    rows, cols = np.nonzero(drawn)
    tall, wide = np.ptp(rows) + 1, np.ptp(cols) + 1
    aspect = tall / wide
    assert abs(aspect / (height / length) - 1) <= ASPECT_TOLERANCE, \
        f"the door is not upright: drawn {tall} px tall, {wide} px wide, against {height:.3f} m by {length:.3f} m"
    # and exactly where model-viewer's camera puts the GLB's own triangles
    expected = _silhouette(data, camera, SIZE)
    iou = float((drawn & expected).sum() / (drawn | expected).sum())
    assert iou > 0.97, f"the drawing is not the door's silhouette: intersection over union {iou:.3f}"
    return {"share": share, "luminance": float(luma.mean()), "aspect": aspect, "iou": iou}


def test_model_viewer_draws_the_door_lit_and_upright_with_its_defaults(browser, site, glbs, tmp_path):  # noqa: F811
    png, camera = _show(browser, site, "door")
    _save(png, "door", tmp_path)
    # model-viewer's default orbit: from the front (+Z) and 15° above
    assert camera["theta"] == pytest.approx(0.0, abs=1e-6) and camera["phi"] == pytest.approx(math.radians(75))
    positions = mesh_of(glbs["door"])["positions"]
    height, length = np.ptp(positions[:, 1]), np.ptp(positions[:, 0])
    assert height == pytest.approx(_shapes.RAIL_REAR, abs=0.004)  # 1.2 m (docs/form.md), along +Y
    assert length == pytest.approx(_shapes.DOOR_LENGTH, abs=0.008)  # 1.1 m (either end within 4 mm)
    stats = _check(png, glbs["door"], camera, height=height, length=length)
    print(json.dumps({"door": stats}))


def test_model_viewer_draws_an_evolution_variant_lit_and_upright(browser, site, glbs, tmp_path):  # noqa: F811
    png, camera = _show(browser, site, "variant")
    _save(png, "variant", tmp_path)
    positions = mesh_of(glbs["variant"])["positions"]
    stats = _check(png, glbs["variant"], camera, height=np.ptp(positions[:, 1]), length=np.ptp(positions[:, 0]))
    print(json.dumps({"variant": stats}))


def test_the_checks_tell_a_door_lying_on_its_back_from_an_upright_one(browser, site, glbs, tmp_path):  # noqa: F811
    """The control: the door with the model's Z up written as glTF's Z, as Loom's GLB writer once did, is drawn
    by model-viewer (lit, where its camera puts it) but flat, 0.2 m tall seen from the front; the test says so."""
    lying = mesh_of(glbs["lying"])["positions"]
    assert np.allclose(lying, _gltf.model_from_gltf(mesh_of(glbs["door"])["positions"]), atol=1e-6)
    png, camera = _show(browser, site, "lying")
    _save(png, "lying", tmp_path)
    with pytest.raises(AssertionError, match="the door is not upright"):
        _check(png, glbs["lying"], camera, height=_shapes.RAIL_REAR, length=_shapes.DOOR_LENGTH)
