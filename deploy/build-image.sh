#!/usr/bin/env bash
# Build the Loom image (deploy/container/Containerfile) here, with no network inside the build:
#   - a Debian 12 base made from Debian's packages (mmdebstrap, then `podman import`): no registry needed;
#   - a wheelhouse of Loom's wheel (`make dist`) and every dependency of loom-mdo[cad,modbus] at the pins of
#     requirements.lock (`pip wheel`, offline from the wheelhouse itself when it already has them).
# Both are kept under .tools/deploy/ between runs. Prints the image's name last.
#   deploy/build-image.sh                       # localhost/loom:dev
#   IMAGE=localhost/loom:x BASE=docker.io/library/python:3.11-slim-bookworm deploy/build-image.sh   # another base
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
export CONTAINERS_CONF=${CONTAINERS_CONF:-$ROOT/deploy/container/containers.conf}
IMAGE=${IMAGE:-localhost/loom:dev}
CACHE=$ROOT/.tools/deploy
PY=$ROOT/.venv/bin/python
mkdir -p "$CACHE"
say() { echo "build-image: $*" >&2; }

# -- the base ---------------------------------------------------------------------------------------------------
PACKAGES=python3,python3-venv,ca-certificates,passwd,libgl1,libgomp1
if [ -z "${BASE:-}" ]; then
  key=$(echo "bookworm $PACKAGES" | sha256sum | cut -c1-12)
  BASE=localhost/loom-base:bookworm-$key
  if ! podman image exists "$BASE"; then
    tarball=$CACHE/base-$key.tar
    if [ ! -s "$tarball" ]; then
      say "making the base with mmdebstrap ($PACKAGES)"
      mmdebstrap --quiet --variant=minbase --include="$PACKAGES" bookworm "$tarball.part.tar"
      mv "$tarball.part.tar" "$tarball"
    fi
    podman import --quiet "$tarball" "$BASE" >/dev/null
  fi
fi

# -- the wheelhouse ---------------------------------------------------------------------------------------------
[ -x "$PY" ] || make setup
ls out/dist/loom_mdo-*.whl >/dev/null 2>&1 && [ -z "$(find proto loom models services adapters cli pyproject.toml \
  -newer "$(ls out/dist/loom_mdo-*.whl | head -1)" -type f -print -quit)" ] || make dist >&2
wheel=$(ls out/dist/loom_mdo-*.whl | head -1)
WHEELS=$CACHE/wheelhouse
mkdir -p "$WHEELS"
rm -f "$WHEELS"/loom_mdo-*.whl
cp "$wheel" "$WHEELS"/
want=("$WHEELS/$(basename "$wheel")[cad,modbus]")
pip_wheel() { "$PY" -m pip wheel --quiet --disable-pip-version-check -c requirements.lock -w "$WHEELS" "$@" "${want[@]}"; }
if ! pip_wheel --no-index --find-links "$WHEELS" 2>/dev/null; then
  say "filling the wheelhouse from the package index (requirements.lock)"
  pip_wheel --find-links "$WHEELS"
fi

# -- the build context and the build ----------------------------------------------------------------------------
[ -x .tools/bin/grpc-health-probe ] || make "$ROOT/.tools/bin/grpc-health-probe" >&2
CONTEXT=$ROOT/out/deploy/context
rm -rf "$CONTEXT" && mkdir -p "$CONTEXT"
mkdir -p "$CONTEXT/loom"
cp -al "$WHEELS" "$CONTEXT/wheels"
mv "$CONTEXT"/wheels/loom_mdo-*.whl "$CONTEXT/loom/"
cp requirements.lock .tools/bin/grpc-health-probe "$CONTEXT"/
# Loom's own requirements with the cad and modbus extras, for the image's layer of dependencies
"$PY" - "$wheel" > "$CONTEXT/deps.txt" <<'PYTHON'
import sys, zipfile
from packaging.requirements import Requirement
with zipfile.ZipFile(sys.argv[1]) as z:
    meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
    lines = z.read(meta).decode().splitlines()
for line in lines:
    if line.startswith("Requires-Dist:"):
        req = Requirement(line.split(":", 1)[1].strip())
        if req.marker is None or any(req.marker.evaluate({"extra": e}) for e in ("", "cad", "modbus")):
            req.marker = None
            print(req)
PYTHON
say "building $IMAGE on $BASE (no network)"
previous=$(podman image inspect --format '{{.Id}}' "$IMAGE" 2>/dev/null || true)
podman build --quiet --format docker --network=none --pull=never --build-arg BASE="$BASE" -f deploy/container/Containerfile \
  -t "$IMAGE" "$CONTEXT" >&2
# the image this one replaces, unless a container still uses it (its layers stay cached for the next build)
now=$(podman image inspect --format '{{.Id}}' "$IMAGE")
[ -z "$previous" ] || [ "$previous" = "$now" ] || podman rmi "$previous" >/dev/null 2>&1 || true
say "$IMAGE: $(podman image inspect --format '{{.Size}}' "$IMAGE" | awk '{printf "%.2f GB", $1 / 1e9}')"
echo "$IMAGE"
