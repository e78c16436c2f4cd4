"""Check DESIGN.md's layers with import-linter, over the package as it installs.

pyproject.toml maps cli/, services/, adapters/ and models/ into the ``loom``
namespace (``package-dir``); grimp, import-linter's graph builder, reads one
folder per root package.  So this script lays the package out as a wheel would
(copies of the .py files under a temporary ``loom/``, per ``package-dir``) and
runs import-linter there with the contracts of pyproject.toml.  Exits non-zero
on a broken contract, as ``lint-imports`` does.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def lay_out(into: Path) -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    package_dir: dict[str, str] = config["tool"]["setuptools"]["package-dir"]
    for package, folder in sorted(package_dir.items(), key=lambda kv: kv[0].count(".")):
        source = ROOT / folder
        target = into.joinpath(*package.split("."))
        for path in source.rglob("*.py"):
            relative = path.relative_to(source)
            if any(part.startswith(".") or part == "__pycache__" for part in relative.parts):
                continue
            if package == "loom" and relative.parts[0] in {p.split(".")[1] for p in package_dir if "." in p}:
                continue  # a folder of the same name under loom/ is not what installs
            dest = target / relative
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest)
    shutil.copy2(ROOT / "pyproject.toml", into / "pyproject.toml")


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="loom-lint-imports-") as tmp:
        lay_out(Path(tmp))
        lint = Path(sys.executable).with_name("lint-imports")
        return subprocess.call([str(lint), "pyproject.toml", "--no-cache"], cwd=tmp,
                               env={"PYTHONPATH": tmp, "PATH": "/usr/bin:/bin"})


if __name__ == "__main__":
    sys.exit(main())
