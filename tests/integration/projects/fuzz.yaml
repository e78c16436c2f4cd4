# The fuzzer's project: a parameter of every type, a unit conversion, an expression and a driven input.
name: fuzz
models:
  probe: {run: "fuzzmodels:Probe"}
  sink: {run: "fuzzmodels:Sink"}
connections:
  - sink.area_cm <- probe.area                 # m**2 -> cm**2
  - sink.scaled = probe.total * 2 + 1
