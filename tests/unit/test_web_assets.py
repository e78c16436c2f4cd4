"""`loom web` from a wheel: every module its pages import, through their import map, is a file the wheel carries.

The graph is walked from the pages themselves (static/*.html's import map, static/*.js's imports, and three.js's
own imports from there on), not from a list: a page that starts importing another three.js addon, or a three.js
release whose addon imports one more file, fails here until pyproject.toml's package-data names it.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path, PurePosixPath

import pytest

ROOT = Path(__file__).resolve().parents[2]
WEB = ROOT / "services" / "web"
THREE = WEB / "node_modules" / "three"
#: A static import or re-export (`import {a} from 'x'`, `export * from 'x'`, `import 'x'`) at the start of a
#: statement; the ones inside JSDoc comments (`* @three_import import ... from ...`) are not at one.
IMPORT = re.compile(r"""(?:^|;)[ \t]*(?:import|export)\b(?:[^;'"]*?\bfrom)?\s*['"]([^'"]+)['"]""", re.M)
IMPORT_MAP = re.compile(r'<script type="importmap">(.*?)</script>', re.S)
#: Where the web app serves three.js from (services/web/_app.py's mounts): URL prefix -> folder of the package.
MOUNTS = {"/vendor/three/build/": "node_modules/three/build/",
          "/vendor/three/examples/jsm/": "node_modules/three/examples/jsm/"}

pytestmark = pytest.mark.skipif(not THREE.is_dir(), reason="three.js is not installed (make web-assets)")


def _import_map() -> dict[str, str]:
    maps = {json.dumps(json.loads(m), sort_keys=True)
            for page in (WEB / "static").glob("*.html") for m in IMPORT_MAP.findall(page.read_text())}
    assert len(maps) == 1, f"the pages' import maps differ: {maps}"
    return json.loads(maps.pop())["imports"]


def _file_of(url: str) -> str:
    """The file, relative to the package, that the app serves at ``url``."""
    for prefix, folder in MOUNTS.items():
        if url.startswith(prefix):
            return folder + url[len(prefix):]
    raise AssertionError(f"{url}: not under a mount of the web app ({', '.join(MOUNTS)})")


def _resolve(spec: str, importer: str, imports: dict[str, str]) -> str:
    """The package-relative file that ``spec``, imported by the package-relative ``importer``, loads."""
    if spec.startswith(("./", "../")):
        parts: list[str] = []
        for part in PurePosixPath(importer).parent.joinpath(spec).parts:
            if part == "..":
                parts.pop()
            elif part != ".":
                parts.append(part)
        return "/".join(parts)
    if spec in imports:
        return _file_of(imports[spec])
    prefix = max((k for k in imports if k.endswith("/") and spec.startswith(k)), key=len, default=None)
    assert prefix is not None, f"{importer}: {spec!r} is neither relative nor in the import map"
    return _file_of(imports[prefix] + spec[len(prefix):])


def reachable() -> set[str]:
    imports = _import_map()
    todo = [f"static/{p.name}" for p in (WEB / "static").glob("*.js")]
    seen: set[str] = set()
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        path = WEB / module
        assert path.is_file(), f"{module}: imported, but not installed in {WEB}"
        todo += [_resolve(spec, module, imports) for spec in IMPORT.findall(path.read_text())]
    return seen


def packaged() -> set[str]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    return {str(p.relative_to(WEB)) for pattern in data["loom.services.web"] for p in WEB.glob(pattern)}


def test_the_import_parser_finds_statements_only() -> None:
    text = ("import {\n  A,\n  B\n} from 'three';\nimport { c } from '../utils/C.js';\nexport * from './d.js';\n"
            "import './side-effect.js';\n/**\n * @three_import import { X } from 'three/addons/X.js';\n */\n"
            "const url = 'loaded from \\'https://example.com/a.bin\\''; // from 'nowhere'\n")
    assert IMPORT.findall(text) == ["three", "../utils/C.js", "./d.js", "./side-effect.js"]


def test_every_module_the_pages_load_is_in_the_wheel() -> None:
    found = reachable()
    assert {"node_modules/three/build/three.module.js", "node_modules/three/build/three.core.js"} <= found
    missing = sorted(found - packaged())
    assert not missing, f"add to pyproject.toml [tool.setuptools.package-data] loom.services.web: {missing}"


def test_three_js_ships_with_its_license_and_nothing_the_pages_do_not_load() -> None:
    extra = packaged() - reachable()
    assert {p for p in extra if p.startswith("node_modules/")} == {"node_modules/three/LICENSE",
                                                                  "node_modules/three/package.json"}
