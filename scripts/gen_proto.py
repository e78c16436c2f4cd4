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


#: The Philote adapter's wire code: generated from the serialized descriptors in philote-mdo's sdist (its
#: generated modules), never copied into the tree; `make setup` downloads the sdist (pinned, with its hash)
#: into .tools/philote/ and runs ``gen_proto.py --philote SDIST``.
PHILOTE_OUT = ROOT / "adapters" / "philote"
#: The files of Philote's contract, as the descriptors name them, and the modules they become under loom.adapters.
PHILOTE_FILES = {"data.proto": "loom/adapters/philote/data.proto",
                 "disciplines.proto": "loom/adapters/philote/disciplines.proto"}


def philote_descriptors(sdist: Path) -> list[bytes]:
    """The serialized FileDescriptorProtos in the ``*_pb2.py`` of philote-mdo's sdist (read as text, never run)."""
    import ast
    import tarfile

    found: dict[str, bytes] = {}
    with tarfile.open(sdist) as tar:
        for member in tar.getmembers():
            if not member.isfile() or not member.name.endswith("_pb2.py") or "/generated/" not in member.name:
                continue
            source = tar.extractfile(member).read().decode("utf-8")
            for node in ast.walk(ast.parse(source)):
                if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "AddSerializedFile" \
                        and node.args and isinstance(node.args[0], ast.Constant):
                    found[member.name] = node.args[0].value
    if not found:
        raise SystemExit(f"gen_proto: no serialized descriptors in {sdist}")
    return [found[k] for k in sorted(found)]


def philote_descriptor_set(sdist: Path) -> bytes:
    """Philote's contract from philote-mdo's sdist as one serialized ``FileDescriptorSet``, its files renamed into
    ``loom/adapters/philote/`` so that the code generated from it imports this package's modules; the proto
    package (``philote``), and so every service and method name on the wire, stays Philote's.  The sdist of
    Loom carries it (setup.py), so that a wheel built from that sdist has the adapter's wire code too."""
    from google.protobuf import descriptor_pb2

    files = descriptor_pb2.FileDescriptorSet()
    for blob in philote_descriptors(sdist):
        fd = descriptor_pb2.FileDescriptorProto.FromString(blob)
        if fd.name not in PHILOTE_FILES:
            raise SystemExit(f"gen_proto: unexpected file {fd.name} in {sdist}")
        fd.name = PHILOTE_FILES[fd.name]
        deps = [PHILOTE_FILES.get(d, d) for d in fd.dependency]
        del fd.dependency[:]
        fd.dependency.extend(deps)
        files.file.append(fd)
    _check_philote(files, sdist)
    return files.SerializeToString()


def _check_philote(files, source: Path) -> None:  # noqa: ANN001
    names = {fd.name for fd in files.file}
    if names != set(PHILOTE_FILES.values()):
        raise SystemExit(f"gen_proto: {source} has {sorted(names)}, expected {sorted(PHILOTE_FILES.values())}")


def generate_philote(source: Path, out: Path = PHILOTE_OUT) -> int:
    """``data_pb2.py``, ``disciplines_pb2.py`` and their ``_grpc`` modules of Philote's contract in ``out``, from
    philote-mdo's sdist or from the descriptor set :func:`philote_descriptor_set` made of it (``*.binpb``)."""
    import shutil
    import tempfile

    from google.protobuf import descriptor_pb2
    from grpc_tools import protoc

    files = descriptor_pb2.FileDescriptorSet.FromString(
        source.read_bytes() if source.suffix == ".binpb" else philote_descriptor_set(source))
    _check_philote(files, source)
    names = {fd.name for fd in files.file}
    from google.protobuf import empty_pb2, struct_pb2  # the well-known files they import, from this protobuf

    for module in (empty_pb2, struct_pb2):
        known = descriptor_pb2.FileDescriptorProto()
        module.DESCRIPTOR.CopyToProto(known)
        files.file.insert(0, known)
    with tempfile.TemporaryDirectory() as tmp:
        descriptor_set = Path(tmp) / "philote.pb"
        descriptor_set.write_bytes(files.SerializeToString())
        rc = protoc.main(["protoc", f"--descriptor_set_in={descriptor_set}", f"--python_out={tmp}", f"--grpc_python_out={tmp}",
                          *sorted(names)])
        if rc != 0:
            print(f"gen_proto: protoc failed with {rc} on Philote's contract", file=sys.stderr)
            return rc
        out.mkdir(parents=True, exist_ok=True)
        for path in (Path(tmp) / "loom" / "adapters" / "philote").glob("*_pb2*.py"):
            shutil.copyfile(path, out / path.name)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--philote":
        sys.exit(generate_philote(Path(sys.argv[2]).resolve()))
    sys.exit(generate(Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else ROOT))
