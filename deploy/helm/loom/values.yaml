# Values of the Loom chart. The one value you must give is the project file:
#
#   helm install door deploy/helm/loom --set-file project=examples/door/project.yaml
#
# Everything else has a default. `helm template` with the same flags shows what would be applied.

# -- The project file's text (YAML), as `loom up` reads it. Every model with `run:` becomes a Deployment and a
# Service (its `replicas:` are the Deployment's replicas); a model with `address:` is served elsewhere and gets
# nothing. The solver reads the same file from a ConfigMap, with every hosted model rewritten as the `address:`
# of its Service (`dns:///…` with gRPC's round_robin for a model with more than one replica).
project: ""

image:
  # -- The one Loom image (deploy/container): every service runs it, chosen by its command.
  repository: localhost/loom
  # -- Defaults to the chart's appVersion (Loom's version).
  tag: ""
  pullPolicy: IfNotPresent
  # -- The image's Python, as an absolute path: an image imported from a tarball has no PATH.
  python: /opt/loom/bin/python

imagePullSecrets: []

# -- Serve plaintext. Required (and only allowed) for a project without a `security:` section: Loom refuses to
# bind a non-loopback address without TLS unless told, and so does this chart. The NetworkPolicy is then the
# only fence around the models, and anyone who reaches the solver's Service may change anything.
insecure: false

# -- The cluster's DNS domain, for the addresses the solver reaches the models at.
clusterDomain: cluster.local

# -- The address the solver reaches a model at, by model name, instead of its Service's (`host:port` or
# `dns:///host:port`), e.g. when no cluster DNS resolves Services (`podman kube play`).
addresses: {}

ports:
  # -- Every model host serves the model on this port (each pod has its own address)...
  model: 50061
  # -- ...and the health service alone, in plaintext, on this one: the probes' port.
  modelHealth: 50062
  # -- The solver's port: services, and people with a certificate.
  solver: 50051
  # -- The solver's token port (TLS, bearer tokens; only for a secured project).
  token: 50052
  # -- The solver's plaintext health port: the probes'.
  solverHealth: 50053

# -- LOOM_LOG_LEVEL of every service.
logLevel: INFO

# -- Settings of every model host; `modelOverrides.NAME` replaces any of them for one model.
model:
  # -- Worker threads of a model host (calls evaluated at once).
  workers: 4
  resources:
    requests: {cpu: 250m, memory: 256Mi}
    limits: {cpu: "1", memory: 1Gi}
  # -- Seconds a model host gets to start (CadQuery's import takes seconds): startupProbe period × threshold.
  startupSeconds: 120
  # -- Extra environment variables, as a list of EnvVar.
  env: []
  nodeSelector: {}
  tolerations: []
  affinity: {}
  podAnnotations: {}

# -- Per model, by its name in the project file, any key of `model:`, e.g. `glass: {resources: {...}}`.
modelOverrides: {}

solver:
  # -- Worker threads of the solver (unary calls and propagations at once; watchers hold none).
  workers: 8
  resources:
    requests: {cpu: 250m, memory: 256Mi}
    limits: {cpu: "1", memory: 1Gi}
  # -- Seconds the solver gets to reach every model, bind and catch up (a re-solve) before it serves.
  startupSeconds: 300
  env: []
  nodeSelector: {}
  tolerations: []
  affinity: {}
  podAnnotations: {}
  service:
    # -- The type of the solver's Service (ClusterIP; LoadBalancer or NodePort to reach it from outside).
    type: ClusterIP
    annotations: {}
  # -- The journal's volume: one PersistentVolumeClaim of the StatefulSet's single pod (one writer).
  persistence:
    size: 1Gi
    # -- "" leaves it to the cluster's default StorageClass.
    storageClassName: ""
    accessModes: [ReadWriteOnce]

# -- Certificates and tokens of a secured project (one with `security:`). Each identity is a Secret named
# FULLNAME-tls-IDENTITY with `tls.crt`, `tls.key` and `ca.crt`: `solver` (or the project's `security.solver`),
# and every hosted model by name. Fill them from a security folder with
# `python deploy/helm/tools/tls-values.py PROJECT -o tls.yaml` (it makes what is missing, as `loom certs init` and `issue` do) and
# `-f tls.yaml`; or create the Secrets yourself (`kubectl create secret generic ... --from-file=...`, see
# deploy/helm/README.md) and set `create: false`.
tls:
  create: true
  # -- The project CA's certificate (PEM).
  ca: ""
  # -- identity -> {crt: PEM, key: PEM}.
  identities: {}
  # -- The token store (`tokens.json` of the security folder, `loom token create`): a Secret FULLNAME-tokens.
  tokens: ""

networkPolicy:
  # -- Let only the solver's pods reach the models' ports (and only the model port: nothing else is open).
  enabled: true
  # -- Who else may reach the models' health port (NetworkPolicyPeer list), e.g. a monitoring namespace; the
  # kubelet's probes come from the node, which network plug-ins let through.
  healthFrom: []
  # -- Who may reach the solver (NetworkPolicyPeer list); empty: anyone (it checks identities itself when
  # secured). With a list, a NetworkPolicy on the solver admits only them (and the health port for anyone).
  solverFrom: []

podDisruptionBudget:
  # -- A PodDisruptionBudget for every model: a drain takes at most this many of its replicas at once.
  enabled: true
  maxUnavailable: 1

# -- Of every pod: not root, and the default seccomp profile.
podSecurityContext:
  runAsNonRoot: true
  runAsUser: 10001
  runAsGroup: 10001
  fsGroup: 10001
  seccompProfile: {type: RuntimeDefault}

# -- Of every container: a read-only root file system (a writable /tmp is mounted), no privileges.
securityContext:
  allowPrivilegeEscalation: false
  readOnlyRootFilesystem: true
  capabilities: {drop: [ALL]}

# -- Labels added to every object.
commonLabels: {}
