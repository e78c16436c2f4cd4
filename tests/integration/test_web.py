"""`loom web` over real HTTP: a real project by `loom up`, the server in its own process, urllib as the client.

What a browser may not do (write without the page's token, from another origin, to another Host), what bad input
gets (a JSON error naming the field, nothing committed), and that a propagation the page starts reaches the
page's event stream as it runs, the committed revision after it.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading

import pytest

from loom.models.pump import operating_point

from loom.client import SolverClient

from .conftest import EXAMPLES, PROJECTS, Running, cli_env, loom
from .webserver import start_web, stop_web

pytestmark = pytest.mark.integration

PUMP = EXAMPLES / "pump" / "project.yaml"


@pytest.fixture(scope="module")
def pump_web(tmp_path_factory):  # noqa: ANN001, ANN201
    """One pump project and one `loom web` for the module; each test reads the head it starts from."""
    base = tmp_path_factory.mktemp("pump-web")
    run_dir = base / ".loom"
    proc = loom(run_dir, "up", str(PUMP), "--state-dir", str(base / "state"), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    run = Running(run_dir, base / "state", info, SolverClient(info["solver"]))
    web = start_web(run.run_dir)
    yield run, web
    stop_web(web)
    run.client.close()
    loom(run_dir, "down")


def error_of(data: bytes) -> dict:
    return json.loads(data)["error"]


def test_a_write_without_the_page_token_from_another_origin_or_not_json_is_refused_and_commits_nothing(pump_web):
    run, web = pump_web
    head = run.client.head()
    body = {"changes": {"pump.shutoff_head": "45 m"}}
    good = {"Content-Type": "application/json", "X-Loom-CSRF": web.csrf}
    for headers, status, reason in [
        ({"Content-Type": "application/json"}, 403, "CSRF"),  # no token
        ({**good, "X-Loom-CSRF": web.csrf[:-1] + ("A" if web.csrf[-1] != "A" else "B")}, 403, "CSRF"),  # a wrong one
        ({**good, "Origin": "http://evil.example"}, 403, "CROSS_ORIGIN"),  # a page of another site
        ({**good, "Content-Type": "text/plain"}, 415, "CONTENT_TYPE"),  # a form post: a "simple" cross-site request
    ]:
        status_, _, data = web.request("POST", "/api/propagate", body, headers=headers)
        assert status_ == status, data
        assert error_of(data)["reason"] == reason
    # another Host (DNS rebinding: a foreign name resolved to 127.0.0.1) is refused before any handler runs
    status_, _, _ = web.request("GET", "/api/project", headers={"Host": "evil.example"})
    assert status_ == 400
    assert run.client.head() == head
    # the same request with the token, from the page's own origin, commits
    result = web.post("/api/propagate", body)
    assert result["revision"] == head + 1 == run.client.head()


@pytest.mark.parametrize(("method", "path", "body", "field", "status"), [
    ("POST", "/api/propagate", {"changes": {"pump.nope": 1}}, "changes.pump.nope", 400),
    ("POST", "/api/propagate", {"changes": {"pump.head": 1}}, "changes.pump.head", 400),  # an output
    ("POST", "/api/propagate", {"changes": {}}, "changes", 400),
    ("POST", "/api/propagate", {"changes": {"pump.shutoff_head": {"x": 1}}}, "changes.pump.shutoff_head", 400),
    ("POST", "/api/propagate", {"changes": {"pump.shutoff_head": 45}, "dry_run": "yes"}, "dry_run", 400),
    ("POST", "/api/propagate", {"changes": {"pump.shutoff_head": 45}, "base_revision": "x"}, "base_revision", 400),
    ("POST", "/api/revert", {}, "revision", 400),
    ("POST", "/api/revert", {"revision": -1}, "revision", 400),
    ("GET", "/api/diff?from=abc", None, "from", 400),
    ("GET", "/api/diff", None, "from", 400),
    ("GET", "/api/log?limit=-1", None, "limit", 400),
    ("GET", "/api/values?revision=1e3", None, "revision", 400),
    ("GET", "/api/blob?path=pump.head", None, "path", 400),  # not a blob
    ("GET", "/api/blob?path=pump.nope", None, "path", 404),
    ("POST", "/api/evolution/sessions/bad$id/mutate", {}, "session", 400),
])
def test_bad_input_is_a_json_error_naming_the_field_and_commits_nothing(pump_web, method, path, body, field, status):
    run, web = pump_web
    head = run.client.head()
    headers = {"Content-Type": "application/json", "X-Loom-CSRF": web.csrf} if method == "POST" else {}
    status_, _, data = web.request(method, path, body, headers=headers)
    assert status_ == status, data
    error = error_of(data)
    assert error["field"] == field, error
    assert error["message"]
    assert run.client.head() == head


def test_a_body_that_is_not_a_json_object_or_too_large_is_refused(pump_web):
    run, web = pump_web
    headers = {"Content-Type": "application/json", "X-Loom-CSRF": web.csrf}
    status, _, data = web.request("POST", "/api/propagate", raw=b"{not json", headers=headers)
    assert status == 400 and error_of(data)["field"] == "body"
    status, _, data = web.request("POST", "/api/propagate", raw=b"[1, 2]", headers=headers)
    assert status == 400 and error_of(data)["field"] == "body"
    status, _, data = web.request("POST", "/api/propagate", raw=b" " * (65 * 1024), headers=headers)
    assert status == 413 and error_of(data)["field"] == "body"


def test_a_solver_error_comes_back_as_json_with_its_code(pump_web):
    run, web = pump_web
    status, _, data = web.request("POST", "/api/propagate", {"changes": {"pump.shutoff_head": "4 kg"}},
                                  headers={"Content-Type": "application/json", "X-Loom-CSRF": web.csrf})
    assert status == 400
    error = error_of(data)
    assert error["code"] == "INVALID_ARGUMENT" and "pump.shutoff_head" in error["message"]
    # a stale base revision: ABORTED, 409
    status, _, data = web.request("POST", "/api/propagate", {"changes": {"pump.shutoff_head": 41},
                                                             "base_revision": run.client.head() + 5},
                                  headers={"Content-Type": "application/json", "X-Loom-CSRF": web.csrf})
    assert status == 409 and error_of(data)["code"] == "ABORTED"


def test_a_propagation_from_the_page_streams_its_events_and_the_revision_then_reads_back(pump_web):
    run, web = pump_web
    got: queue.Queue = queue.Queue()
    opened = threading.Event()

    def listen() -> None:
        for kind, data in web.events():
            opened.set()
            got.put((kind, data))

    # the stream's first bytes are a comment; the listener has its connection once a first event arrives, so
    # a dry run first (nothing committed), whose events are then also checked
    threading.Thread(target=listen, daemon=True).start()
    head = run.client.head()
    dry = None
    while not opened.is_set():  # each dry run publishes; the first one the listener sees opens it
        dry = web.post("/api/propagate", {"changes": {"pump.shutoff_head": "30 m"}, "dry_run": True})
        opened.wait(2)
    assert dry["dry_run"] and dry["revision"] == head
    result = web.post("/api/propagate", {"changes": {"pump.shutoff_head": "4700 cm"}, "message": "from the web"})
    expected_head, _ = operating_point(shutoff_head=47.0)
    assert result["revision"] == head + 1
    pump_head = next(c for c in result["changes"] if c["path"] == "pump.head")
    assert pump_head["new"] == pytest.approx(expected_head, rel=1e-6) and pump_head["unit"] == "m"
    seen: list[tuple[str, dict]] = []

    def arrived() -> bool:  # the revision (from the solver's watch) and the propagation's end: two streams, any order
        return any(k == "revision" and d["revision"] == result["revision"] for k, d in seen) and any(
            k == "propagation" and d["id"] == result["propagation"] and d["kind"] in ("committed", "failed")
            for k, d in seen)
    while not arrived():
        seen.append(got.get(timeout=60))
    mine = [d for k, d in seen if k == "propagation" and d["id"] == result["propagation"]]
    kinds = [d["kind"] for d in mine]
    assert kinds[0] == "begin" and kinds[-1] == "committed"
    assert {"started", "finished", "loop"} <= set(kinds)  # pump and pipe are a loop: its iterations are shown
    assert mine[-1]["revision"] == result["revision"]
    revision = next(d for k, d in seen if k == "revision" and d["revision"] == result["revision"])
    assert revision["message"] == "from the web" and revision["author"] == "web"
    assert set(revision["timings"]) == {"pump", "pipe"}
    # and it reads back: values, log, diff, then a revert as one more revision
    values = web.get("/api/values")
    assert values["revision"] == result["revision"]
    assert values["values"]["pump.shutoff_head"] == {"value": 47.0, "unit": "m"}
    assert web.get("/api/log?limit=1")["revisions"][0]["revision"] == result["revision"]
    diff = web.get(f"/api/diff?from={head}&to={result['revision']}")
    assert {c["path"] for c in diff["changes"]} >= {"pump.shutoff_head", "pump.head", "pipe.flow"}
    reverted = web.post("/api/revert", {"revision": head})
    assert reverted["revision"]["revision"] == result["revision"] + 1
    assert run.client.get(["pump.shutoff_head"])["pump.shutoff_head"] != 47.0


def test_the_pages_and_three_js_are_served_from_local_files_with_a_strict_policy(pump_web):
    _, web = pump_web
    for page in ("/", "/door", "/evolution"):
        status, headers, data = web.request("GET", page)
        assert status == 200
        policy = headers["content-security-policy"]
        assert "default-src 'self'" in policy and "script-src 'self' 'sha256-" in policy
        assert b"https://" not in data and b"http://" not in data  # nothing from elsewhere
    status, headers, data = web.request("GET", "/vendor/three/build/three.module.js")
    assert status == 200 and b"three.core.js" in data
    package = json.loads((EXAMPLES.parent / "services" / "web" / "package.json").read_text())
    assert f"REVISION = '{package['dependencies']['three'].split('.')[1]}'".encode() in web.request(
        "GET", "/vendor/three/build/three.core.js")[2]
    for traversal in ("/static/../_app.py", "/static/%2e%2e/_app.py", "/vendor/three/build/../package.json"):
        assert web.request("GET", traversal)[0] == 404


def test_the_evolution_page_says_when_no_evolution_service_runs(pump_web):
    _, web = pump_web
    status = web.get("/api/evolution")
    assert status["available"] is False and "loom evolve serve" in status["message"]


def test_in_a_secured_project_the_page_acts_with_the_callers_token_and_its_roles(up):
    run = up(PROJECTS / "secure_pump.yaml")
    tokens = {name: run.loom("token", "create", name, "--role", role, check=True).stdout.strip()
              for name, role in (("alice", "pipe_fitter"), ("bob", "operator"))}
    alice = start_web(run.run_dir, env={"LOOM_TOKEN": tokens["alice"]})
    try:
        head = alice.get("/api/project")["head_revision"]
        status, _, data = alice.request("POST", "/api/propagate", {"changes": {"pump.shutoff_head": 45}}, headers={
            "Content-Type": "application/json", "X-Loom-CSRF": alice.csrf})
        assert status == 403
        error = error_of(data)
        assert error["code"] == "PERMISSION_DENIED" and "alice" in error["message"]
        assert alice.get("/api/project")["head_revision"] == head
    finally:
        stop_web(alice)
    bob = start_web(run.run_dir, env={"LOOM_TOKEN": tokens["bob"]})
    try:
        result = bob.post("/api/propagate", {"changes": {"pump.shutoff_head": 45}})
        assert result["revision"] == head + 1
        assert bob.get("/api/log?limit=1")["revisions"][0]["author"] == "bob"  # the token's name, not "web"
    finally:
        stop_web(bob)


def test_loom_web_refuses_a_non_loopback_address_without_tls(tmp_path):
    run_dir = tmp_path / ".loom"
    for host in ("0.0.0.0", "192.0.2.1", "::"):
        proc = subprocess.run([sys.executable, "-m", "loom", "web", "--host", host, "--port", "0"],
                              capture_output=True, text=True, env=cli_env(run_dir), cwd=tmp_path, timeout=60)
        assert proc.returncode == 1
        assert f"refusing to serve the workbench on {host} without TLS" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "loom", "web", "--https-cert", "x.crt"], capture_output=True,
                          text=True, env=cli_env(run_dir), cwd=tmp_path, timeout=60)
    assert proc.returncode == 1 and "--https-cert and --https-key go together" in proc.stderr


# -- exporting a variant from the evolution page ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def form_web(tmp_path_factory):  # noqa: ANN001, ANN201
    """The door's form model alone (the door project's options), `loom evolve serve` and `loom web --genes` with
    examples/door/genes.yaml less its verdicts and constraints (they read the glass, cost and ergonomics models);
    one session started from the page's API, mutated once: (web, solver client, session id)."""
    import yaml

    base = tmp_path_factory.mktemp("form-web")
    door = yaml.safe_load((EXAMPLES / "door" / "project.yaml").read_text())
    project = base / "project.yaml"
    project.write_text(yaml.safe_dump({"name": "door-form", "models": {"form": door["models"]["form"]},
                                       "solver": {k: v for k, v in door["solver"].items() if k != "state"}}))
    genes = yaml.safe_load((EXAMPLES / "door" / "genes.yaml").read_text())
    genes = {k: v for k, v in genes.items() if k not in ("verdicts", "constraints", "on_violation", "max_resamples")}
    (base / "genes.yaml").write_text(yaml.safe_dump(genes))
    run_dir = base / ".loom"
    proc = loom(run_dir, "up", str(project), "--state-dir", str(base / "state"), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    evo = loom(run_dir, "evolve", "serve", "--json")
    assert evo.returncode == 0, evo.stderr
    web = start_web(run_dir, "--genes", str(base / "genes.yaml"))
    client = SolverClient(info["solver"])
    try:
        sid = web.post("/api/evolution/sessions", {"seed": 11, "rate": 1.5})["session"]["id"]
        assert web.post(f"/api/evolution/sessions/{sid}/mutate", {})["generation"]["number"] == 1
        yield web, client, sid
    finally:
        client.close()
        stop_web(web)
        loom(run_dir, "down")


def export(web, sid: str, body: dict, **headers: str) -> tuple[int, dict[str, str], bytes]:  # noqa: ANN001
    """(status, headers with lower-case names, body) of one export request."""
    status, got, data = web.request("POST", f"/api/evolution/sessions/{sid}/export", body, headers={
        "Content-Type": "application/json", "X-Loom-CSRF": web.csrf, "Origin": web.url.rstrip("/"), **headers})
    return status, {k.lower(): v for k, v in got.items()}, data


def test_a_variant_exports_as_step_stl_and_glb_downloads_named_by_its_id_and_nothing_is_committed(form_web):
    import io

    import numpy as np
    import trimesh

    from loom.models.form._gltf import model_from_gltf

    from ..unit.gltf_check import assert_valid, mesh_of

    web, solver, sid = form_web
    head = solver.head()
    files = {}
    # "3" is of the head generation (1): the file is named by the id the service answers with, not the request
    for fmt, variant, media in (("step", "1.3", "model/step"), ("stl", "1.3", "model/stl"),
                                ("glb", "3", "model/gltf-binary")):
        status, headers, data = export(web, sid, {"variant": variant, "format": fmt})
        assert status == 200, data[:400]
        assert headers["content-type"] == media
        assert headers["content-disposition"] == f'attachment; filename="variant-1.3.{fmt}"'
        assert headers["x-loom-variant"] == "1.3" and headers["cache-control"] == "no-store"
        files[fmt] = data
    assert files["step"].startswith(b"ISO-10303-21;")
    assert_valid({"variant 1.3": files["glb"]})
    glb = mesh_of(files["glb"])
    assert glb["doc"]["nodes"][0]["name"] == "door"  # the form model's own export of the variant's inputs
    skin = model_from_gltf(glb["positions"])  # metres, the model's frame (Z up), as the STL is
    stl = trimesh.load(io.BytesIO(files["stl"]), file_type="stl")
    assert np.allclose(stl.bounds, 1000 * np.array([skin.min(axis=0), skin.max(axis=0)]), atol=1.0)  # mm
    # printable at 1:10: a closed solid, its skin at a tenth of the size, 2 mm thick by default
    status, headers, data = export(web, sid, {"variant": "1.3", "format": "stl", "printable": True, "scale": "1:10"})
    assert status == 200, data[:400]
    assert headers["content-disposition"] == 'attachment; filename="variant-1.3.stl"'
    solid = trimesh.load(io.BytesIO(data), file_type="stl")
    assert solid.is_watertight and solid.is_winding_consistent and solid.volume > 0
    outer = 1000 * 0.1 * np.array([skin.min(axis=0), skin.max(axis=0)])
    assert np.allclose(solid.bounds, outer, atol=2.5)  # the inner skin lies within the 2 mm wall of the outer
    tri = glb["positions"][glb["triangles"]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()  # m²
    assert solid.volume == pytest.approx(2.0 * area * 1e6 * 0.1**2, rel=0.1)  # wall × area at scale, mm³
    # a printable GLB (a number for the scale works too) passes the validator
    status, _, data = export(web, sid, {"variant": "1.3", "format": "glb", "printable": True, "scale": 0.1})
    assert status == 200, data[:400]
    assert_valid({"printable 1.3": data})
    assert solver.head() == head  # exporting commits nothing


@pytest.mark.parametrize("body, field", [
    ({"variant": "1.3", "format": "obj"}, "format"),
    ({"variant": "1.3"}, "format"),
    ({"variant": "1.3", "format": ["stl"]}, "format"),
    ({"variant": "../../etc/passwd", "format": "stl"}, "variant"),
    ({"format": "stl"}, "variant"),
    ({"variant": "1.3", "format": "stl", "printable": "yes"}, "printable"),
    ({"variant": "1.3", "format": "stl", "scale": "1:0"}, "scale"),
    ({"variant": "1.3", "format": "stl", "scale": "ten"}, "scale"),
    ({"variant": "1.3", "format": "stl", "scale": 50}, "scale"),
    ({"variant": "1.3", "format": "stl", "scale": True}, "scale"),
    ({"variant": "1.3", "format": "step", "scale": "1:10"}, "scale"),
    ({"variant": "1.3", "format": "step", "printable": True}, "printable"),
    ({"variant": "1.3", "format": "stl", "printable": True, "resolution": 100000}, "resolution"),
    ({"variant": "1.3", "format": "stl", "printable": True, "thickness_mm": -1}, "thickness_mm"),
])
def test_a_bad_export_is_a_json_error_naming_the_field(form_web, body, field):
    web, _, sid = form_web
    status, headers, data = export(web, sid, body)
    assert status == 400, data[:300]
    assert headers["content-type"] == "application/json" and "content-disposition" not in headers
    error = error_of(data)
    assert error["field"] == field and error["message"], error


def test_an_export_without_the_page_token_or_of_an_unknown_variant_is_refused(form_web):
    web, _, sid = form_web
    status, _, data = export(web, sid, {"variant": "1.3", "format": "stl"}, **{"X-Loom-CSRF": "guess"})
    assert status == 403 and error_of(data)["field"] == "X-Loom-CSRF"
    status, _, data = export(web, sid, {"variant": "1.3", "format": "stl"}, Origin="http://evil.example")
    assert status == 403 and error_of(data)["reason"] == "CROSS_ORIGIN"
    status, _, data = export(web, "no-such-session", {"variant": "1.3", "format": "stl"})
    assert status == 404, data[:300]
    status, _, data = export(web, sid, {"variant": "7.3", "format": "stl"})  # no generation 7
    assert status in (400, 404) and error_of(data)["message"], data[:300]
