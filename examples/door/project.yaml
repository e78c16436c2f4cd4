# The car door of DESIGN.md: the door surface drives its moveable glass subsystem,
# which is priced; the surface is also scored for occupant ergonomics.
name: door
models:
  form: {run: "loom.models.form:DoorForm", options: {lattice_shape: [5, 2, 3]}}   # 3 node rows: sill, beltline, roof rail
  glass: {run: "loom.models.glass:GlassSubsystem", replicas: 2}   # CadQuery holds the GIL: two processes build side by side
  cost: {run: "loom.models.cost:DoorGlassCost", options: {}}   # options: {regulators: [{name, rating, price}]}
  ergonomics: {run: "loom.models.ergonomics:Ergonomics"}
connections:
  # form -> glass: the window opening trims the pane; the beltline and the cavity
  # below it decide whether the pane can drop into the door.
  - glass.window_outline <- form.window_outline
  - glass.beltline_height <- form.beltline_height
  - glass.cavity_depth <- form.cavity_depth
  - glass.glass_radius <- form.glass_radius
  # glass -> cost
  - cost.pane_area <- glass.pane_area
  - cost.pane_mass <- glass.pane_mass
  - cost.pane_thickness <- glass.pane_thickness
  - cost.channel_length <- glass.channel_length
  - cost.regulator_load <- glass.regulator_load
  # form -> ergonomics
  - ergonomics.frame_top_height <- form.frame_top_height
  - ergonomics.beltline_height <- form.beltline_height
  - ergonomics.b_pillar_x <- form.b_pillar_x
  - ergonomics.b_pillar_width <- form.b_pillar_width
solver:
  tolerance: 1e-9
  max_iterations: 50
  model_timeout: 60 s
  state: ../../.loom/door      # journal folder relative to the project file
