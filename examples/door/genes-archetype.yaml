# The bevel-box archetype of the thesis (section 4.3, figures 4-4 and 4-5) in the door project:
# `loom evolve start examples/door/genes-archetype.yaml`.  The form's base surface is the box of
# the door's bounding volume with its edges rounded (`set:` puts form.shape at "archetype" in
# every variant, whatever the project's head says); the one gene is the bevel radius, in metres,
# up to nearly the box's largest (its depth less 0.1 %, 0.137 m).  The window sits on the flat face, so
# the glass is flat (the form reports 100 m, the glass subsystem's flattest) and the same for
# every variant: what evolves is the corner treatment, and the verdicts price it.
name: door-archetype
phenotype: form
set: {form.shape: archetype}
genes:
  - {path: form.bevel_radius, name: bevel, scale: 0.03, bounds: [0.005, 0.135]}
verdicts: [glass.fits_in_door, cost.unit_cost, form.surface_area]
constraints:
  - glass.fits_in_door == true
on_violation: mark
