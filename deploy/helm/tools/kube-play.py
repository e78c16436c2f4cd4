#!/usr/bin/env python3
"""The chart's rendered manifests, in the form `podman kube play` takes, to run a project without a cluster.

    helm template door deploy/helm/loom --set-file project=examples/door/project.yaml --set insecure=true \
        --set image.tag=dev | python deploy/helm/tools/kube-play.py > door-play.yaml
    podman kube play --network NET door-play.yaml

podman runs Pods, Deployments, ConfigMaps, Secrets and PersistentVolumeClaims but no StatefulSet, and it
emulates no Service, NetworkPolicy or PodDisruptionBudget, and it binds every declared containerPort on the
host. So the StatefulSet becomes a Deployment of one
replica and its claim template a PersistentVolumeClaim (the same pod spec, volumes and command); Services,
NetworkPolicies and PodDisruptionBudgets are dropped, and so are the containers' ports but those published. Reach the models by the names podman gives their pods
(render with `--set addresses.MODEL=HOST:PORT`), and the solver with `--publish HOST_PORT` (below).
"""

from __future__ import annotations

import argparse
import copy
import sys

import yaml

KEPT = {"ConfigMap", "Secret", "Deployment", "PersistentVolumeClaim", "Pod"}


def convert(docs: list[dict], *, publish: dict[str, int] | None = None) -> list[dict]:
    """``publish``: container port name -> host port, as hostPorts of the solver on loopback (its Service's stand-in)."""
    out = []
    for doc in docs:
        if doc["kind"] == "StatefulSet":
            spec = copy.deepcopy(doc["spec"])
            name = doc["metadata"]["name"]
            pod = spec["template"]["spec"]
            for claim in spec.pop("volumeClaimTemplates", []):
                claim_name = f"{claim['metadata']['name']}-{name}-0"  # the name the StatefulSet's claim would have
                out.append({"apiVersion": "v1", "kind": "PersistentVolumeClaim",
                            "metadata": {"name": claim_name, "labels": claim["metadata"].get("labels", {})},
                            "spec": claim["spec"]})
                pod.setdefault("volumes", []).append({"name": claim["metadata"]["name"],
                                                      "persistentVolumeClaim": {"claimName": claim_name}})
            deployment = {"apiVersion": "apps/v1", "kind": "Deployment", "metadata": copy.deepcopy(doc["metadata"]),
                          "spec": {"replicas": 1, "selector": spec["selector"], "template": spec["template"],
                                   "strategy": {"type": "Recreate"}}}
            out.append(deployment)
        elif doc["kind"] in KEPT:
            out.append(doc)
    for doc in out:
        if doc["kind"] == "Deployment":
            solver = doc["metadata"]["labels"].get("app.kubernetes.io/component") == "solver"
            for c in doc["spec"]["template"]["spec"]["containers"]:
                # podman binds every declared containerPort on the host: keep only the solver's published ones
                c["ports"] = [{**p, "hostPort": publish[p["name"]], "hostIP": "127.0.0.1"} for p in c.get("ports", [])
                              if solver and publish and p["name"] in publish]
                if not c["ports"]:
                    del c["ports"]
    # ConfigMaps, Secrets and claims first: the pods mount them
    return sorted(out, key=lambda d: d["kind"] in ("Deployment", "Pod"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("manifests", nargs="?", default="-", help="helm template's output (default: stdin)")
    parser.add_argument("--publish", action="append", default=[], metavar="PORTNAME=HOSTPORT",
                        help="a port of the solver on the host, e.g. grpc=50051 (repeatable)")
    args = parser.parse_args(argv)
    text = sys.stdin.read() if args.manifests == "-" else open(args.manifests).read()
    publish = {k: int(v) for k, _, v in (p.partition("=") for p in args.publish)}
    docs = [d for d in yaml.safe_load_all(text) if d]
    yaml.safe_dump_all(convert(docs, publish=publish), sys.stdout, sort_keys=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
