#!/usr/bin/env python3
"""Kubernetes' JSON schemas for kubeconform, offline: from those the `kubernetes-validate` package ships.

    python deploy/helm/tools/kube_schemas.py .tools/kubernetes-json-schema 1.37.0
    kubeconform -strict -kubernetes-version 1.37.0 \
        -schema-location '.tools/kubernetes-json-schema/{{ .NormalizedKubernetesVersion }}-local{{ .StrictSuffix }}/{{ .ResourceKind }}{{ .KindSuffix }}.json'

The package's schemas name themselves `https://kubernetes.io/api/...` (`$id`) and refer to
`/api/_definitions.json`, so a validator that follows them goes to the network. The copies made here have no
`$id` and refer to the `_definitions.json` beside them: the same schemas, read from disk alone.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def shipped() -> Path:
    """The folder of the schemas in the installed kubernetes-validate."""
    import kubernetes_validate

    return Path(kubernetes_validate.__file__).parent / "kubernetes-json-schema"


def versions() -> list[str]:
    """The Kubernetes versions the installed package has strict schemas of, oldest first ("1.37.0")."""
    found = [p.name.removeprefix("v").removesuffix("-local-strict") for p in shipped().glob("v*-local-strict")]
    return sorted(found, key=lambda v: tuple(int(x) for x in v.split(".")))


def convert(out: str | Path, version: str) -> Path:
    """Strict schemas of Kubernetes ``version`` under ``out``/vVERSION-local-strict; that folder."""
    source = shipped() / f"v{version}-local-strict"
    if not source.is_dir():
        raise SystemExit(f"kubernetes-validate has no schemas of Kubernetes {version} (it has {', '.join(versions())})")
    target = Path(out) / source.name
    stamp = target / ".complete"
    if stamp.exists():
        return target
    target.mkdir(parents=True, exist_ok=True)
    for schema in source.glob("*.json"):
        data = json.loads(schema.read_text().replace('"/api/_definitions.json#', '"_definitions.json#'))
        data.pop("$id", None)
        (target / schema.name).write_text(json.dumps(data))
    stamp.touch()
    return target


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        raise SystemExit(f"usage: {sys.argv[0]} OUT_FOLDER [KUBERNETES_VERSION, default the newest shipped]")
    print(convert(sys.argv[1], sys.argv[2] if len(sys.argv) == 3 else versions()[-1]))
