version: v2
# proto/ is the contract. .tools/proto holds google/rpc/*.proto, copied by `make lint` from the pinned
# googleapis-common-protos (no registry is reachable here), only so that imports of google.rpc.Status resolve.
modules:
  - path: proto
  - path: .tools/proto
lint:
  use:
    - STANDARD
  ignore:
    - .tools/proto
breaking:
  use:
    - FILE
  ignore:
    - .tools/proto
