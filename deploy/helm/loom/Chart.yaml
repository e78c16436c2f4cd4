apiVersion: v2
name: loom
description: >-
  Loom on Kubernetes: any Loom project file rendered into manifests — a Deployment and a Service per hosted
  model, the solver as a StatefulSet with its journal on a PersistentVolumeClaim, the project file as a
  ConfigMap, the certificates as Secrets, gRPC probes, a PodDisruptionBudget and a NetworkPolicy.
type: application
version: 0.1.0
appVersion: "0.2.0"
kubeVersion: ">=1.27.0-0"   # native gRPC probes
keywords: [loom, grpc, mdo, engineering-models]
