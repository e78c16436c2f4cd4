# The door's gene spec for `loom evolve start examples/door/genes.yaml` (docs/evolution.md).
#
# The form's lattice is 5 x 2 x 3 nodes (examples/door/project.yaml): node (i, j, k) counts
# i = 0..4 along the door (x, hinge to B-pillar), j = 0..1 through it (y, inner and outer),
# k = 0..2 up it (z: the sill, the beltline, the roof rail); form.lattice[i,j,k,c] is its
# displacement, component c = 0 x, 1 y, 2 z, in metres.  Nothing is mirrored front to back:
# a door is not symmetric (the hinge edge is not the B-pillar edge, the beltline rises).
#
# Fixed by default (`fixed:`; take a pattern out to let those nodes evolve): the hinge face
# (i = 0) and the rear face (i = 4), whose nodes carry the front and rear shut lines, and the
# sill (k = 0).  No gene or handle may move them, so the door keeps fitting the body side.
#
# The genes: six styling handles, the way designers talk (each moves a group of nodes, both
# layers j alike; a handle is an offset that starts at 0), then the free nodes one component
# at a time (i = 1..3, k = 1..2: 36 genes), and the B-pillar bone.
#   beltline_wedge  +: the beltline rises toward the rear (z of the belt nodes, 1/4, 1/2, 3/4 of it)
#   roof_crown      +: the roof rail bows up in the middle (z of the top nodes, sin(pi i / 4))
#   tumblehome      +: the greenhouse leans further in (-y of the top nodes)
#   tuck_under      +: the body above the sill moves out, so the lower door tucks under more (y of belt and top)
#   a_pillar_rake   +: the top of the A-pillar moves rearward, raking it more (x of the front top nodes)
#   b_pillar_height   the skeleton bone along the B-pillar (form.b_pillar_scale): its height grows by the factor
name: door-styling
phenotype: form
defaults: {scale: 0.03, bounds: [-0.08, 0.08]}   # V_scale and tolerance bounds, m
fixed:
  - "form.lattice[0,*,*,*]"    # the hinge face: the front shut line
  - "form.lattice[4,*,*,*]"    # the rear face: the rear shut line
  - "form.lattice[*,*,0,*]"    # the sill
genes:
  - name: beltline_wedge
    scale: 0.04
    bounds: [-0.1, 0.1]
    moves: {"form.lattice[1,0,1,2]": 0.25, "form.lattice[1,1,1,2]": 0.25, "form.lattice[2,0,1,2]": 0.5, "form.lattice[2,1,1,2]": 0.5, "form.lattice[3,0,1,2]": 0.75, "form.lattice[3,1,1,2]": 0.75}
  - name: roof_crown
    scale: 0.03
    bounds: [-0.06, 0.06]
    moves: {"form.lattice[1,0,2,2]": 0.7071, "form.lattice[1,1,2,2]": 0.7071, "form.lattice[2,0,2,2]": 1, "form.lattice[2,1,2,2]": 1, "form.lattice[3,0,2,2]": 0.7071, "form.lattice[3,1,2,2]": 0.7071}
  - name: tumblehome
    scale: 0.03
    bounds: [-0.06, 0.08]
    moves: {"form.lattice[1,0,2,1]": -1, "form.lattice[1,1,2,1]": -1, "form.lattice[2,0,2,1]": -1, "form.lattice[2,1,2,1]": -1, "form.lattice[3,0,2,1]": -1, "form.lattice[3,1,2,1]": -1}
  - name: tuck_under
    scale: 0.02
    bounds: [-0.04, 0.05]
    moves: {"form.lattice[1,0,1,1]": 1, "form.lattice[1,0,2,1]": 1, "form.lattice[1,1,1,1]": 1, "form.lattice[1,1,2,1]": 1, "form.lattice[2,0,1,1]": 1, "form.lattice[2,0,2,1]": 1, "form.lattice[2,1,1,1]": 1, "form.lattice[2,1,2,1]": 1, "form.lattice[3,0,1,1]": 1, "form.lattice[3,0,2,1]": 1, "form.lattice[3,1,1,1]": 1, "form.lattice[3,1,2,1]": 1}
  - name: a_pillar_rake
    scale: 0.05
    bounds: [-0.1, 0.12]
    moves: {"form.lattice[1,0,2,0]": 1, "form.lattice[1,1,2,0]": 1, "form.lattice[2,0,2,0]": 0.5, "form.lattice[2,1,2,0]": 0.5}
  - {path: "form.lattice[1,0,1,0]"}
  - {path: "form.lattice[1,0,1,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[1,0,1,2]"}
  - {path: "form.lattice[1,0,2,0]"}
  - {path: "form.lattice[1,0,2,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[1,0,2,2]"}
  - {path: "form.lattice[1,1,1,0]"}
  - {path: "form.lattice[1,1,1,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[1,1,1,2]"}
  - {path: "form.lattice[1,1,2,0]"}
  - {path: "form.lattice[1,1,2,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[1,1,2,2]"}
  - {path: "form.lattice[2,0,1,0]"}
  - {path: "form.lattice[2,0,1,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[2,0,1,2]"}
  - {path: "form.lattice[2,0,2,0]"}
  - {path: "form.lattice[2,0,2,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[2,0,2,2]"}
  - {path: "form.lattice[2,1,1,0]"}
  - {path: "form.lattice[2,1,1,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[2,1,1,2]"}
  - {path: "form.lattice[2,1,2,0]"}
  - {path: "form.lattice[2,1,2,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[2,1,2,2]"}
  - {path: "form.lattice[3,0,1,0]"}
  - {path: "form.lattice[3,0,1,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[3,0,1,2]"}
  - {path: "form.lattice[3,0,2,0]"}
  - {path: "form.lattice[3,0,2,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[3,0,2,2]"}
  - {path: "form.lattice[3,1,1,0]"}
  - {path: "form.lattice[3,1,1,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[3,1,1,2]"}
  - {path: "form.lattice[3,1,2,0]"}
  - {path: "form.lattice[3,1,2,1]", scale: 0.015, bounds: [-0.04, 0.04]}
  - {path: "form.lattice[3,1,2,2]"}
  - {path: form.b_pillar_scale, name: b_pillar_height, scale: 0.1, bounds: [0.8, 1.4]}
# Read from each variant's dry run and shown on the contact sheet.
verdicts: [glass.fits_in_door, cost.unit_cost, ergonomics.ingress_ok, ergonomics.head_clearance_ingress_95m]
constraints:
  - cost.unit_cost <= 55 EUR
  - glass.fits_in_door == true
on_violation: mark      # or resample: make generations only of variants that pass
max_resamples: 4
