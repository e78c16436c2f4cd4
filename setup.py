"""The build hook of Loom's package; setuptools reads everything else from pyproject.toml.

It does the two things pyproject.toml cannot:

* **The build generates the contract's Python code.** ``build_py`` runs scripts/gen_proto.py
  (grpcio-tools, pinned in ``[build-system]``) into the build directory, so every wheel -- from the
  tree or from the sdist -- carries the ``*_pb2*.py`` of its own proto/, never stale code lying in
  the tree's loom/v1/; nothing of a generated package is taken from the tree, by the wheel or the sdist.  An editable install
  generates into the tree, as ``make setup`` does.
* **The wheel carries the Philote adapter's wire code**, generated like the contract's from Philote's
  descriptors: from philote-mdo's sdist (``LOOM_PHILOTE_SDIST``, else the one ``make setup`` downloads
  into .tools/philote/), which the sdist of Loom turns into ``proto/philote/philote.binpb`` so that a
  wheel built from it has them too.  Without either, the build says so and the wheel goes without them
  (``loom philote`` then says what is missing).
* **The list of packages is checked.** ``[tool.setuptools] packages`` must name every package under
  each folder of ``package-dir`` (``find_packages``) and every package generated from proto/, and
  nothing else; otherwise the build stops and says what to add or remove, so a new subpackage
  cannot be left out of the wheel.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tomllib
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

ROOT = Path(__file__).resolve().parent
GENERATED_FILES = ("*_pb2.py", "*_pb2_grpc.py", "*_pb2.pyi")
#: Philote's contract as a descriptor set, in the sdist only (made from philote-mdo's sdist by the sdist command).
PHILOTE_SET = Path("proto") / "philote" / "philote.binpb"
PHILOTE_PACKAGE = "loom.adapters.philote"


def _gen_proto():
    spec = importlib.util.spec_from_file_location("gen_proto", ROOT / "scripts" / "gen_proto.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def generated_packages() -> list[str]:
    """What gen_proto.py writes: the package of every proto/loom/**/*.proto and those between it and ``loom``,
    less any whose ``__init__.py`` in the tree is hand-written (that one is an ordinary package)."""
    names: set[str] = set()
    for proto in (ROOT / "proto" / "loom").rglob("*.proto"):
        parts = proto.parent.relative_to(ROOT / "proto").parts
        names.update(".".join(parts[:i]) for i in range(2, len(parts) + 1))

    def handwritten(name: str) -> bool:
        init = ROOT.joinpath(*name.split("."), "__init__.py")
        return init.exists() and not init.read_text(encoding="utf-8").startswith('"""Generated')

    return sorted(name for name in names if not handwritten(name))


def found_packages(package_dir: dict[str, str]) -> list[str]:
    """Every package under each folder of ``package-dir``, named in the package that folder is mapped to."""

    def owner(name: str) -> str:  # the mapping that decides a package's folder: the longest prefix
        return max((p for p in package_dir if name == p or name.startswith(p + ".")), key=len)

    generated = set(generated_packages())
    found: set[str] = set()
    for package, folder in package_dir.items():
        for name in [package, *(f"{package}.{sub}" for sub in find_packages(where=str(ROOT / folder)))]:
            # loom/cli/ would not be what installs as loom.cli (cli/ is); generated ones are the build's
            if owner(name) == package and name not in generated:
                found.add(name)
    return sorted(found | generated)


def check_packages(config: dict) -> None:
    listed = set(config.get("packages", []))
    found = set(found_packages(config["package-dir"]))
    if listed != found:
        raise SystemExit("setup.py: pyproject.toml [tool.setuptools] packages is not the tree's packages: "
                         f"add {sorted(found - listed)}, remove {sorted(listed - found)}")


def philote_source() -> Path | None:
    """Where Philote's contract comes from: the sdist's descriptor set, philote-mdo's sdist, or nothing."""
    if (ROOT / PHILOTE_SET).is_file():
        return ROOT / PHILOTE_SET
    given = os.environ.get("LOOM_PHILOTE_SDIST", "")
    if given:
        if not Path(given).is_file():
            raise SystemExit(f"setup.py: LOOM_PHILOTE_SDIST={given}: no such file")
        return Path(given).resolve()
    found = sorted((ROOT / ".tools" / "philote").glob("philote_mdo-*.tar.gz"))
    return found[-1] if found else None


def _without_philote() -> None:
    print("setup.py: no philote-mdo sdist (LOOM_PHILOTE_SDIST, or `make setup`'s .tools/philote/): the build "
          "goes without the Philote adapter's wire code", file=sys.stderr)


class Sdist(sdist):
    """``sdist``, with Philote's contract as a descriptor set (``proto/philote/philote.binpb``) for the wheel."""

    def make_release_tree(self, base_dir: str, files: list[str]) -> None:
        super().make_release_tree(base_dir, files)
        source = philote_source()
        if source is None:
            _without_philote()
            return
        target = Path(base_dir) / PHILOTE_SET
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(source.read_bytes() if source.suffix == ".binpb"
                           else _gen_proto().philote_descriptor_set(source))


class BuildPy(build_py):
    """``build_py``, then the contract's Python code generated from proto/ into the build directory."""

    def find_package_modules(self, package: str, package_dir: str) -> list[tuple[str, str, str]]:
        if package in generated_packages():
            return []  # generated by run(), never copied from the tree (where it may be missing or stale)
        modules = super().find_package_modules(package, package_dir)
        if package == PHILOTE_PACKAGE and not self.editable_mode:  # the same for Philote's wire code
            modules = [m for m in modules if "_pb2" not in m[1]]
        return modules

    def find_data_files(self, package: str, src_dir: str) -> list[str]:
        if package in generated_packages():
            return []  # nor the tree's *.pyi of it, which setuptools would otherwise take as data (sdist too)
        return super().find_data_files(package, src_dir)

    def run(self) -> None:
        super().run()
        self._generate(ROOT if self.editable_mode else Path(self.build_lib))  # editable: loom/ is the tree's
        if not self.editable_mode:  # (an editable install has make setup's, in adapters/philote/)
            self._generate_philote(self._philote_dir())
            if not (ROOT / "services" / "web" / "node_modules" / "three" / "build").is_dir():
                print("setup.py: three.js is not installed in services/web/ (make web-assets): the build goes "
                      "without the files `loom web` serves", file=sys.stderr)

    def _philote_dir(self) -> Path:
        return Path(self.build_lib).joinpath(*PHILOTE_PACKAGE.split("."))

    def _generate_philote(self, out: Path) -> None:
        for stale in out.glob("*_pb2*.py"):
            stale.unlink()
        source = philote_source()
        if source is None:
            _without_philote()
        elif _gen_proto().generate_philote(source, out) != 0:
            raise SystemExit(f"setup.py: generating Philote's wire code from {source} failed")

    def _generate(self, out: Path) -> None:
        for package in generated_packages():  # nothing stale from an earlier build of another proto/
            folder = out.joinpath(*package.split("."))
            for pattern in GENERATED_FILES if folder.is_dir() else ():
                for path in folder.glob(pattern):
                    path.unlink()
        try:
            rc = _gen_proto().generate(out)
        except ImportError as exc:
            raise SystemExit(f"setup.py: generating the contract's code needs grpcio-tools and "
                             f"googleapis-common-protos (pyproject.toml [build-system]): {exc}") from exc
        if rc != 0:
            raise SystemExit(f"setup.py: scripts/gen_proto.py failed ({rc})")

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if not self.editable_mode:
            for package in generated_packages():
                folder = Path(self.build_lib).joinpath(*package.split("."))
                outputs += sorted(str(p) for p in [*folder.glob("*.py"), *folder.glob("*.pyi")])
            outputs += sorted(str(p) for p in self._philote_dir().glob("*_pb2*.py") if str(p) not in outputs)
        return outputs


check_packages(tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"])
setup(cmdclass={"build_py": BuildPy, "sdist": Sdist})
