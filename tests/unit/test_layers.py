"""The import contracts of pyproject.toml cover every module of core (`lint-imports` checks them)."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _contracts() -> dict[str, dict]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return {c["name"]: c for c in config["tool"]["importlinter"]["contracts"]}


def generated_packages() -> set[str]:
    """The packages scripts/gen_proto.py generates from proto/loom/: loom.v1, loom.evolution, ..."""
    return {f"loom.{d.name}" for d in (ROOT / "proto" / "loom").iterdir() if d.is_dir()}


def test_every_core_module_is_forbidden_to_import_the_layers_above():
    core = {f"loom.{p.stem}" for p in (ROOT / "loom").glob("*.py") if p.stem not in ("__init__", "__main__")}
    core |= generated_packages()
    contract = next(c for name, c in _contracts().items() if name.startswith("Core imports nothing above it"))
    assert set(contract["source_modules"]) == core
    assert set(contract["forbidden_modules"]) == {"loom.cli", "loom.services", "loom.adapters", "loom.models"}


def test_the_layers_name_every_mapped_folder():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    mapped = {p for p in config["tool"]["setuptools"]["package-dir"] if p != "loom"}
    layers = next(c for c in _contracts().values() if c["type"] == "layers")["layers"]
    assert {m.strip() for layer in layers for m in layer.split("|")} == mapped


def test_each_mapped_folder_is_linked_under_loom_so_a_bare_lint_imports_sees_the_installed_layout():
    """grimp reads the one folder ``loom`` is found in; from the project's root that is the source ``loom/``."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    for package, folder in config["tool"]["setuptools"]["package-dir"].items():
        if package == "loom":
            continue
        link = ROOT.joinpath(*package.split("."))
        assert link.is_symlink() and link.resolve() == (ROOT / folder).resolve(), f"{link} -> {ROOT / folder}"
        assert not link.readlink().is_absolute(), f"{link}: a relative link, to hold in any clone"


def test_every_generated_package_installs():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    folders = {p.parent.relative_to(ROOT / "proto") for p in (ROOT / "proto" / "loom").rglob("*.proto")}
    generated = {".".join(f.parts[:n]) for f in folders for n in range(2, len(f.parts) + 1)}
    assert generated >= {"loom.v1", "loom.evolution", "loom.evolution.v1"}
    assert generated <= set(config["tool"]["setuptools"]["packages"])
