# The door project (examples/door/project.yaml) as the containers of deploy/compose.yaml run it: every model
# at its compose service's name, glass at the two replicas behind one name (gRPC's round_robin over dns:///),
# and secured, so that the services speak mutual TLS and people and CI bring a token.
name: door
models:
  form: {address: "form:50071"}
  glass: {address: "dns:///glass:50071"}
  cost: {address: "cost:50071"}
  ergonomics: {address: "ergonomics:50071"}
connections:
  - glass.window_outline <- form.window_outline
  - glass.beltline_height <- form.beltline_height
  - glass.cavity_depth <- form.cavity_depth
  - glass.glass_radius <- form.glass_radius
  - cost.pane_area <- glass.pane_area
  - cost.pane_mass <- glass.pane_mass
  - cost.pane_thickness <- glass.pane_thickness
  - cost.channel_length <- glass.channel_length
  - cost.regulator_load <- glass.regulator_load
  - ergonomics.frame_top_height <- form.frame_top_height
  - ergonomics.beltline_height <- form.beltline_height
  - ergonomics.b_pillar_x <- form.b_pillar_x
  - ergonomics.b_pillar_width <- form.b_pillar_width
solver:
  tolerance: 1e-9
  max_iterations: 50
  model_timeout: 60 s
  state: ../.loom/deploy      # for a solver on the host; the container's journal is its volume (LOOM_STATE_DIR)
security:
  dir: secrets                # deploy/secrets/: the CA, certificates and tokens, made by deploy/certs.sh
  roles:
    designer: {write: [form.*], evolve: true}
    engineer: {write: ["*"], revert: true, resolve: true}
  grants:
    evolution: designer       # the evolution service commits evolved forms as itself
