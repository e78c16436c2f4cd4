"""Generate the Python code of the contract from proto/ (run by `make setup` and by the package build).

Every ``proto/loom/**/*.proto`` becomes ``loom/**/<name>_pb2.py`` (with ``_pb2_grpc.py`` and ``.pyi``):
``loom.v1`` (the platform) and ``loom.evolution.v1`` (the evolution service). The
generated modules are build output: never edited, never committed.  ``google/rpc``
protos come from the installed googleapis-common-protos, which also provides their
Python code at run time.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEADER = '"""Generated from proto/{package} by scripts/gen_proto.py; do not edit."""\n'


def include_paths() -> list[Path]:
    """proto/, protoc's well-known types, and googleapis-common-protos' google/rpc."""
    import google.rpc.status_pb2
    from grpc_tools import protoc

    googleapis = Path(google.rpc.status_pb2.__file__).resolve().parent.parent.parent
    return [ROOT / "proto", Path(protoc.__file__).parent / "_proto", googleapis]


def generate(out: Path = ROOT) -> int:
    from grpc_tools import protoc

    protos = sorted(str(p.relative_to(ROOT / "proto")) for p in (ROOT / "proto" / "loom").rglob("*.proto"))
    args = ["protoc", *(f"-I{p}" for p in include_paths()), f"--python_out={out}", f"--grpc_python_out={out}",
            f"--pyi_out={out}", *protos]
    rc = protoc.main(args)
    if rc != 0:
        print(f"gen_proto: protoc failed with {rc}", file=sys.stderr)
        return rc
    for proto in protos:
        folder = Path(proto).parent
        for package in [folder, *folder.parents][:-1]:
            init = out / package / "__init__.py"
            if package.parts == ("loom",):
                continue  # loom/__init__.py is ours
            if not init.exists() or init.read_text().startswith('"""Generated'):
                init.write_text(HEADER.format(package=package.as_posix()))
    return 0


if __name__ == "__main__":
    sys.exit(generate(Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else ROOT))
