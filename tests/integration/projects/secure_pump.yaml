# The pump of examples/pump, secured: mutual TLS between the solver and its models, tokens for people,
# and roles that say who may change what (docs/security.md).
name: secure_pump
models:
  pump: {run: "loom.models.pump:Pump"}
  pipe: {run: "loom.models.pump:Pipe"}
connections:
  - pipe.head <- pump.head
  - pump.flow = pipe.flow * 0.98
solver:
  tolerance: 1e-10
  max_iterations: 200
  aitken: true
  state: ../../../.loom/state/secure_pump
security:
  roles:
    pipe_fitter: {write: [pipe.*]}
    operator: {write: [pump.*, pipe.*], revert: true}
  grants:
    evolution: viewer
    modbus: {write: [pump.shutoff_head, pump.curve]}   # the Modbus bridge acts as itself
