"""Loom as a user installs it: the sdist, the wheel built from it, and `pip install .`, in fresh venvs.

The package is built from a copy of the tree: the sdist and its wheel from a copy holding stale generated
code in loom/v1/ (as every developer's tree does after `make setup`), which neither may ship; `pip install .`
from a copy without loom/v1/ (the issue: "package directory 'loom/v1' does not exist").  The dependencies
are resolved once from the registry, constrained to requirements.lock, into a wheelhouse; the builds and
the fresh venvs then install from it alone (--no-index), so the registry is asked once and the rest is
quick and repeatable.  In each venv, from a folder outside the repository: `loom --version`, then `loom up`
of the pump example (from the sdist), `loom get`, `loom set`, `loom down`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tomllib
import urllib.request
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

from .conftest import ROOT

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
NAME = PYPROJECT["project"]["name"]
VERSION = PYPROJECT["project"]["version"]
STEM = f"{NAME.replace('-', '_')}-{VERSION}"  # the sdist's folder and the wheel's name
LOCK = ROOT / "requirements.lock"
# Not copied into the build: the venv, tools, run state, build output, caches, the Node host's packages.
SKIP = {".git", ".venv", ".tools", ".loom", "out", "build", "dist", "node_modules", "__pycache__"}
WEB = ROOT / "services" / "web"
#: philote-mdo's sdist, which `make setup` downloads: the build makes the Philote adapter's wire code from it.
PHILOTE_SDISTS = sorted((ROOT / ".tools" / "philote").glob("philote_mdo-*.tar.gz"))
#: What `loom web` prints once it listens (tests/integration/webserver.py reads the same line).
WEB_READY = re.compile(r"^loom web: serving .* at (http://\S+/) ")
INSTALL_TIMEOUT = 900


def lock_pins() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        if "==" in line and not line.lstrip().startswith("#"):
            name, version = line.split("==")
            pins[_canonical(name)] = version.strip()
    return pins


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def run(cmd: list[str | Path], *, cwd: Path, env: dict[str, str] | None = None,
        timeout: float = INSTALL_TIMEOUT) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise AssertionError(f"{' '.join(map(str, cmd))} exited {proc.returncode}:\n"
                             f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return proc


def copy_tree(into: Path) -> Path:
    def ignore(folder: str, names: list[str]) -> set[str]:
        if Path(folder).resolve().is_relative_to(WEB / "node_modules"):
            return set()  # three.js as `make web-assets` installs it (its build/ too): the wheel carries it
        skipped = {n for n in names if n in SKIP or n.endswith(".egg-info") or n.startswith(".")}
        if Path(folder).resolve() == WEB:
            skipped.discard("node_modules")
        # the tree's generated code (make setup's), never what the build ships
        skipped |= {n for n in names if (Path(folder) / n).is_file() and _generated(Path(folder) / n)}
        if Path(folder).resolve() == ROOT / "loom":
            skipped.add("v1")
        return skipped

    shutil.copytree(ROOT, into, ignore=ignore, symlinks=True)  # loom/cli etc. stay links, as in a clone
    return into


def generated_versions(files: dict[str, str]) -> tuple[Version, Version]:
    """The grpcio and protobuf versions the generated code demands, from the generated files' text."""
    grpc = {Version(v) for name, text in files.items() if name.endswith("_pb2_grpc.py")
            for v in re.findall(r"^GRPC_GENERATED_VERSION = '([^']+)'", text, re.M)}
    gencode = {Version(".".join(m)) for name, text in files.items() if name.endswith("_pb2.py")
               for m in re.findall(r"ValidateProtobufRuntimeVersion\(\s*_runtime_version\.Domain\.PUBLIC,"
                                   r"\s*(\d+),\s*(\d+),\s*(\d+),", text)}
    assert len(grpc) == 1 and len(gencode) == 1, (grpc, gencode)
    return grpc.pop(), gencode.pop()


def floor(requirements: list[str], name: str) -> Version:
    req = next(Requirement(r) for r in requirements if _canonical(Requirement(r).name) == name)
    floors = [Version(s.version) for s in req.specifier if s.operator in (">=", "==", "~=")]
    assert floors, f"{req}: no floor"
    return max(floors)


def clean_env(venv: Path, **extra: str) -> dict[str, str]:
    """A user's shell with the venv first on PATH: no PYTHONPATH, no LOOM_* of the test run."""
    env = {"PATH": f"{venv / 'bin'}{os.pathsep}/usr/bin{os.pathsep}/bin", "HOME": os.environ.get("HOME", "/tmp"),
           "LANG": "C.UTF-8", "VIRTUAL_ENV": str(venv)}
    env.update(extra)
    return env


def with_philote(env: dict[str, str]) -> dict[str, str]:
    """``env`` naming philote-mdo's sdist for the build (LOOM_PHILOTE_SDIST, setup.py)."""
    return {**env, "LOOM_PHILOTE_SDIST": str(PHILOTE_SDISTS[-1])}


def offline(wheelhouse: Path) -> dict[str, str]:
    """pip (and the isolated build environments it or `build` starts) installing from the wheelhouse only."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_") and k not in {"PYTHONPATH", "VIRTUAL_ENV"}}
    env.update(PIP_NO_INDEX="1", PIP_FIND_LINKS=str(wheelhouse), PIP_DISABLE_PIP_VERSION_CHECK="1")
    return env


# -- fast: the pins and floors as written ------------------------------------------------------------------
def test_build_pins_are_the_locks():
    pins = lock_pins()
    for requirement in PYPROJECT["build-system"]["requires"]:
        req = Requirement(requirement)
        for spec in req.specifier:
            if spec.operator == "==":
                assert spec.version == pins[_canonical(req.name)], f"[build-system] {req} but the lock has " \
                                                                   f"{pins[_canonical(req.name)]}"
    assert floor(PYPROJECT["build-system"]["requires"], "grpcio-tools") == Version(pins["grpcio-tools"])
    assert floor(PYPROJECT["project"]["optional-dependencies"]["dev"], "grpcio-tools") == Version(pins["grpcio-tools"])


def test_dependency_floors_are_what_the_generated_code_demands():
    generated = {p.name: p.read_text() for p in (ROOT / "loom").rglob("*_pb2*.py")}
    if not generated:
        pytest.fail("the contract's code is not generated: run `make setup`")
    grpc, gencode = generated_versions(generated)
    dependencies = PYPROJECT["project"]["dependencies"]
    assert floor(dependencies, "grpcio") >= grpc
    assert floor(dependencies, "protobuf") >= gencode
    assert Requirement(next(d for d in dependencies if d.startswith("protobuf"))).specifier.contains(str(gencode))


# -- slow: build, install, run -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The sdist and the wheel built from it (`python -m build`), and the wheelhouse of everything they need."""
    base = tmp_path_factory.mktemp("install")
    wheelhouse = base / "wheelhouse"
    run([sys.executable, "-m", "pip", "download", "--quiet", "-d", wheelhouse, "-c", LOCK,
         *PYPROJECT["build-system"]["requires"]], cwd=base)

    tree = copy_tree(base / "tree")
    for proto in (tree / "proto" / "loom").rglob("*.proto"):  # what an old `make setup` leaves: never shipped
        stem = proto.relative_to(tree / "proto").with_suffix("")
        stale = tree / stem.parent
        stale.mkdir(parents=True, exist_ok=True)
        (stale / "__init__.py").write_text(f'"""Generated from proto/{stem.parent} by scripts/gen_proto.py."""\n')
        for name in (f"{stem.name}_pb2.py", f"{stem.name}_pb2.pyi", "removed_pb2.py", "removed_pb2.pyi"):
            (stale / name).write_text("raise ImportError('stale generated code from the tree')\n")
    # and the SOURCES.txt of an older editable install, which setuptools reads back when it writes the sdist's
    listed = sorted(p.relative_to(tree).as_posix() for p in (tree / "loom").rglob("*_pb2*"))
    egg_info = tree / f"{NAME.replace('-', '_')}.egg-info"
    egg_info.mkdir()
    (egg_info / "SOURCES.txt").write_text("\n".join(["setup.py", *listed]) + "\n")
    dist = base / "dist"
    assert PHILOTE_SDISTS, "no philote-mdo sdist in .tools/philote/ (make setup downloads it)"
    philote = tree / "adapters" / "philote"  # stale wire code in the tree, which the build must not take
    for name in ("data_pb2.py", "disciplines_pb2.py"):
        (philote / name).write_text("raise ImportError('stale generated code from the tree')\n")
    run([sys.executable, "-m", "build", "--outdir", dist, tree], cwd=base, env=with_philote(offline(wheelhouse)))
    sdist, wheel = dist / f"{STEM}.tar.gz", dist / f"{STEM}-py3-none-any.whl"
    assert sdist.exists() and wheel.exists(), sorted(p.name for p in dist.iterdir())

    # The wheel's dependencies, resolved from the registry within the lock's pins.
    run([sys.executable, "-m", "pip", "download", "--quiet", "-d", wheelhouse, "-c", LOCK, wheel], cwd=base)
    with tarfile.open(sdist) as tar:
        tar.extractall(base / "sdist", filter="data")
    return {"base": base, "sdist": sdist, "wheel": wheel, "wheelhouse": wheelhouse,
            "examples": base / "sdist" / STEM / "examples"}


def _generated(path: Path) -> bool:
    """What scripts/gen_proto.py wrote into the tree (make setup): not the tree's sources."""
    return "_pb2" in path.name or (path.name == "__init__.py" and path.read_text().startswith('"""Generated'))


def _members_of_sdist(sdist: Path) -> set[str]:
    with tarfile.open(sdist) as tar:
        return {m.name.removeprefix(f"{STEM}/") for m in tar.getmembers() if m.isfile()}


def _source_files(root: Path) -> set[str]:
    return {p.relative_to(ROOT).as_posix() for p in root.rglob("*")
            if p.is_file() and not any(part == "__pycache__" or part.startswith(".") for part in p.parts)}


@pytest.mark.integration
@pytest.mark.timeout(INSTALL_TIMEOUT)
def test_the_sdist_carries_proto_examples_scenarios_and_the_build_but_no_generated_code(built):
    members = _members_of_sdist(built["sdist"])
    for folder in ("proto", "examples", "scenarios"):
        expected = _source_files(ROOT / folder)
        assert expected and expected <= members, f"{folder}/ missing from the sdist: {sorted(expected - members)}"
    assert {"setup.py", "pyproject.toml", "MANIFEST.in", "README.md", "requirements.lock",
            "scripts/gen_proto.py", "proto/philote/philote.binpb"} <= members  # (Philote's contract, for the wheel)
    assert not [m for m in members if "_pb2" in m or m.startswith("loom/v1/")]


@pytest.mark.integration
@pytest.mark.timeout(INSTALL_TIMEOUT)
def test_the_wheel_holds_every_module_of_the_tree_and_the_code_generated_by_the_build(built):
    package_dir: dict[str, str] = PYPROJECT["tool"]["setuptools"]["package-dir"]
    mapped = {p.split(".")[1] for p in package_dir if "." in p}  # loom/cli/ would not be what installs as loom.cli
    expected: set[str] = set()
    for package, folder in package_dir.items():
        for path in (ROOT / folder).rglob("*.py"):
            relative = path.relative_to(ROOT / folder)
            if "__pycache__" in relative.parts or _generated(path) or (folder == "loom" and relative.parts[0] in mapped):
                continue
            expected.add("/".join([*package.split("."), *relative.parts]))
    # package data: the files pyproject.toml's package-data names, found in the tree by its globs (`loom web`'s pages)
    for package, patterns in PYPROJECT["tool"]["setuptools"].get("package-data", {}).items():
        mapped_as = max((p for p in package_dir if package == p or package.startswith(p + ".")), key=len)
        folder = ROOT / package_dir[mapped_as] / Path(*package[len(mapped_as):].split(".")[1:])
        for pattern in patterns:
            for path in folder.glob(pattern):
                if path.is_file():
                    expected.add("/".join([*package.split("."), *path.relative_to(folder).parts]))
    for proto in (ROOT / "proto" / "loom").rglob("*.proto"):
        stem = proto.relative_to(ROOT / "proto").with_suffix("").as_posix()
        expected |= {f"{stem}_pb2.py", f"{stem}_pb2_grpc.py", f"{stem}_pb2.pyi"}
        parts = Path(stem).parent.parts
        expected |= {"/".join([*parts[:i], "__init__.py"]) for i in range(2, len(parts) + 1)}
    philote = {f"loom/adapters/philote/{p.name}" for p in (ROOT / "adapters" / "philote").glob("*_pb2*.py")}
    assert philote, "adapters/philote/ has no wire code: make setup generates it"
    expected |= philote  # the same modules that make setup generates in the tree, generated by the build

    with zipfile.ZipFile(built["wheel"]) as whl:
        names = {n for n in whl.namelist() if not n.startswith(f"{STEM}.dist-info/")}
        assert names == expected, f"missing: {sorted(expected - names)}; not from the tree: {sorted(names - expected)}"
        solver = whl.read("loom/v1/solver_pb2.py").decode()
        metadata = Parser().parsestr(whl.read(f"{STEM}.dist-info/METADATA").decode())
        entry_points = whl.read(f"{STEM}.dist-info/entry_points.txt").decode()
        generated = {n: whl.read(n).decode() for n in names if "_pb2" in n}
    assert "Generated by the protocol buffer compiler" in solver
    assert not [n for n, text in generated.items() if "stale generated code" in text]

    assert metadata["Name"] == NAME and metadata["Version"] == VERSION
    assert re.search(r"^loom = loom\.cli:main$", entry_points, re.M)
    requires = [r for r in metadata.get_all("Requires-Dist") if "extra ==" not in r]
    grpc, gencode = generated_versions({n: text for n, text in generated.items() if n.endswith(".py")})
    assert floor(requires, "grpcio") >= grpc and floor(requires, "protobuf") >= gencode
    assert not [r for r in requires if _canonical(Requirement(r).name) == "cadquery"]  # extra `cad` only


def check_installed(venv: Path, examples: Path, work: Path) -> None:
    """From a folder outside the repository, as a user: the version, then the pump example up, read, set, down."""
    work.mkdir()
    shutil.copytree(examples / "pump", work / "pump")
    env = clean_env(venv, LOOM_RUN_DIR=str(work / ".loom"))
    loom = venv / "bin" / "loom"
    run([venv / "bin" / "python", "-m", "pip", "check"], cwd=work, env=env)
    assert run([loom, "--version"], cwd=work, env=env).stdout.strip() == f"loom {VERSION} (distribution {NAME})"
    where = run([venv / "bin" / "python", "-c", "import loom, loom.v1.solver_pb2 as s, loom.models.pump as p; "
                 "print(loom.__file__, s.__file__, p.__file__, loom.__version__)"], cwd=work, env=env).stdout.split()
    assert all(Path(f).is_relative_to(venv) for f in where[:3]), where
    assert where[3] == VERSION
    generic = subprocess.run([venv / "bin" / "python", "-c", "import models"], cwd=work, env=env,
                             capture_output=True, text=True)
    assert generic.returncode != 0  # the package-dir mapping keeps generic names out of site-packages
    philote = run([venv / "bin" / "python", "-c", "from loom.adapters.philote import _wire as w; "
                   "d = w.disciplines_pb2.DESCRIPTOR; print(w.__file__, d.package, *sorted(d.services_by_name))"],
                  cwd=work, env=env).stdout.split()
    assert Path(philote[0]).is_relative_to(venv) and philote[1] == "philote"  # Philote's package, on the wire
    assert "ExplicitService" in philote[2:], philote

    run([loom, "up", "pump/project.yaml", "--state-dir", work / "state", "--json"], cwd=work, env=env, timeout=120)
    try:
        status = json.loads(run([loom, "status", "--json"], cwd=work, env=env, timeout=60).stdout)
        assert {s["name"]: s["health"] for s in status["services"]} == {
            "pump": "SERVING", "pipe": "SERVING", "solver": "SERVING"}
        got = json.loads(run([loom, "get", "pump.flow", "pipe.flow", "--json"], cwd=work, env=env, timeout=60).stdout)
        assert got["revision"] == 1
        assert got["values"]["pump.flow"]["value"] == pytest.approx(0.98 * got["values"]["pipe.flow"]["value"]
                                                                    * 1000 / 60, rel=1e-6)
        run([loom, "set", "pipe.static_head=6 m", "--json"], cwd=work, env=env, timeout=60)
        after = json.loads(run([loom, "get", "pipe.flow", "--json"], cwd=work, env=env, timeout=60).stdout)
        assert after["revision"] == 2 and after["values"]["pipe.flow"]["value"] < got["values"]["pipe.flow"]["value"]
        check_web(loom, work, env)
    finally:
        subprocess.run([loom, "down"], cwd=work, env=env, capture_output=True, timeout=60)


def check_web(loom: Path, work: Path, env: dict[str, str]) -> None:
    """`loom web` of the installed package serves its pages and the three.js they import (the wheel carries it)."""
    proc = subprocess.Popen([loom, "web", "--port", "0"], cwd=work, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        lines = []
        for line in proc.stdout:  # the readiness line, or the process's end
            lines.append(line)
            if (ready := WEB_READY.match(line)) is not None:
                break
        else:
            raise AssertionError(f"loom web exited {proc.wait()}: {''.join(lines)}")
        url = ready.group(1)
        with urllib.request.urlopen(url + "door", timeout=30) as page:
            assert page.status == 200 and b"importmap" in page.read()
        for served, source in (("vendor/three/build/three.module.js", "build/three.module.js"),
                               ("vendor/three/examples/jsm/loaders/GLTFLoader.js", "examples/jsm/loaders/GLTFLoader.js")):
            with urllib.request.urlopen(url + served, timeout=30) as got:
                assert got.read() == (WEB / "node_modules" / "three" / source).read_bytes(), served
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        if proc.stdout is not None:
            proc.stdout.close()


@pytest.mark.integration
@pytest.mark.timeout(INSTALL_TIMEOUT)
def test_the_wheel_in_a_fresh_venv_runs_an_example(built):
    base = built["base"]
    venv = base / "venv-wheel"
    run([sys.executable, "-m", "venv", venv], cwd=base)
    run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", built["wheel"]], cwd=base,
        env=offline(built["wheelhouse"]))
    check_installed(venv, built["examples"], base / "work-wheel")


@pytest.mark.integration
@pytest.mark.timeout(INSTALL_TIMEOUT)
def test_pip_install_dot_of_a_tree_without_generated_code_runs_an_example(built):
    base = built["base"]
    tree = copy_tree(base / "tree-clean")
    assert not (tree / "loom" / "v1").exists()
    venv = base / "venv-dot"
    run([sys.executable, "-m", "venv", venv], cwd=base)
    run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", "."], cwd=tree,
        env=with_philote(offline(built["wheelhouse"])))
    check_installed(venv, built["examples"], base / "work-dot")
