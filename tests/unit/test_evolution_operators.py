"""Properties of the evolution operators and sessions (loom.models.evolution), without a network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loom import ValidationError
from loom.models.evolution import (
    Gene,
    GeneSpec,
    Session,
    judge,
    mate_average,
    mate_select,
    mutate,
    spec_from_dict,
    steer,
)

ROOT = Path(__file__).resolve().parents[2]
SETTINGS = settings(max_examples=60, deadline=None)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def genes_in_bounds(draw, size=st.integers(1, 12)):  # noqa: ANN001, ANN201
    n = draw(size)
    lo = np.array(draw(st.lists(finite, min_size=n, max_size=n)))
    width = np.array(draw(st.lists(st.floats(0.0, 5.0), min_size=n, max_size=n)))
    hi = lo + width
    t = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)))
    centre = np.clip(lo + t * width, lo, hi)
    scale = np.array(draw(st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n)))
    return centre, scale, lo, hi


@SETTINGS
@given(genes_in_bounds(), st.floats(0.0, 20.0), st.integers(0, 2**32 - 1), st.integers(1, 8))
def test_mutation_stays_inside_the_tolerance_bounds(g, rate, seed, count):
    centre, scale, lo, hi = g
    out = mutate(centre, scale, lo, hi, rate=rate, rng=np.random.default_rng(seed), count=count)
    assert out.shape == (count, centre.size)
    assert np.all(out >= lo) and np.all(out <= hi)


@SETTINGS
@given(genes_in_bounds(), st.integers(0, 2**32 - 1))
def test_rate_zero_reproduces_the_parent(g, seed):
    centre, scale, lo, hi = g
    out = mutate(centre, scale, lo, hi, rate=0.0, rng=np.random.default_rng(seed), count=8)
    assert np.array_equal(out, np.repeat(centre[None], 8, axis=0))


@SETTINGS
@given(st.integers(2, 5), st.integers(1, 10), st.integers(0, 2**32 - 1), st.data())
def test_random_selection_takes_every_gene_group_whole_from_one_parent(n_parents, n_genes, seed, data):
    units = np.array(data.draw(st.lists(st.integers(0, 3), min_size=n_genes, max_size=n_genes)))
    units = np.unique(units, return_inverse=True)[1]  # dense unit numbers
    # Parent p holds p + gene/100, so each child element names its parent.
    parents = np.arange(n_parents)[:, None] + np.arange(n_genes)[None, :] / 100.0
    children = mate_select(parents, rng=np.random.default_rng(seed), count=8, units=units)
    source = np.rint(children - np.arange(n_genes)[None, :] / 100.0).astype(int)
    assert np.all((source >= 0) & (source < n_parents))
    assert np.allclose(children, source + np.arange(n_genes)[None, :] / 100.0)
    for u in np.unique(units):
        members = np.where(units == u)[0]
        assert np.all(source[:, members] == source[:, members[:1]])


@SETTINGS
@given(st.integers(2, 4), st.integers(1, 10), st.data())
def test_weighted_averaging_is_exact(n_parents, n_genes, data):
    parents = np.array(data.draw(st.lists(st.lists(finite, min_size=n_genes, max_size=n_genes),
                                          min_size=n_parents, max_size=n_parents)))
    weights = np.array(data.draw(st.lists(st.floats(0.0, 10.0), min_size=n_parents, max_size=n_parents)))
    if weights.sum() <= 0:
        weights[0] = 1.0
    child = mate_average(parents, weights)
    w = weights / weights.max()  # the same sum_i w_i P_i / sum_i w_i, computed without subnormal round-off
    expected = (w[:, None] * parents).sum(axis=0) / w.sum()
    assert np.allclose(child, expected, rtol=1e-12, atol=1e-12)


def test_weighted_averaging_refuses_negative_or_zero_weights():
    with pytest.raises(ValueError, match="must be finite, >= 0 and not all 0"):
        mate_average(np.zeros((2, 3)), [0.0, 0.0])
    with pytest.raises(ValueError, match="must be finite, >= 0"):
        mate_average(np.zeros((2, 3)), [1.0, -1.0])


@SETTINGS
@given(st.integers(1, 8), st.integers(0, 2**32 - 1), st.floats(0.05, 1.0), st.floats(0.0, 0.9))
def test_steering_moves_toward_liked_and_away_from_disliked_variants(n_genes, seed, a, momentum):
    rng = np.random.default_rng(seed)
    state = rng.uniform(-1, 1, n_genes)
    lo, hi = np.full(n_genes, -100.0), np.full(n_genes, 100.0)
    liked, disliked = state + rng.uniform(-1, 1, n_genes), state + rng.uniform(-1, 1, n_genes)
    for variant, weight, sense in ((liked, a, 1.0), (disliked, -a, -1.0)):
        if np.allclose(variant, state):
            continue
        direction, centre = steer(state, np.zeros(n_genes), variant[None], [weight], momentum=momentum, lower=lo,
                                  upper=hi)
        assert sense * np.dot(centre - state, variant - state) > 0
        assert np.allclose(direction, weight * (variant - state))
    # The old direction carries on with weight B.
    old = rng.uniform(-1, 1, n_genes)
    direction, _ = steer(state, old, liked[None], [a], momentum=momentum, lower=lo, upper=hi)
    assert np.allclose(direction, momentum * old + a * (liked - state))


# -- sessions --------------------------------------------------------------------------------------------------------
def mirrored_spec(pairs: int = 3) -> GeneSpec:
    genes, groups = [], {}
    for k in range(pairs):
        groups[f"g{k}"] = True
        genes.append(Gene(f"m.a[{k}]", 0.3, -1.0, 1.0, group=f"g{k}"))
        genes.append(Gene(f"m.a[{pairs + k}]", 0.3, -1.0, 1.0, group=f"g{k}", sign=-1.0))
    genes.append(Gene("m.s", 0.2, 0.5, 2.0))
    return GeneSpec(tuple(genes), name="test", groups=groups)


def new_session(seed: int = 1, spec: GeneSpec | None = None) -> Session:
    spec = spec or mirrored_spec()
    n = sum(1 for g in spec.genes if g.index)
    return Session("t", seed, spec, {"m.a": np.zeros(n), "m.s": 1.0}, 0)


def run_operations(s: Session) -> list[np.ndarray]:
    out = [np.array([v.genes for v in s.start(rate=2.0).members])]
    out.append(np.array([v.genes for v in s.mutate(rate=1.5).members]))
    out.append(np.array([v.genes for v in s.steer([(2, 0.8), (5, -0.4)]).members]))
    out.append(np.array([v.genes for v in s.mate(["3", "0.6"]).members]))
    s.undo()
    out.append(np.array([v.genes for v in s.mate(["1", "7"], mode="average", weights=[2, 1]).members]))
    out.append(np.array([v.genes for v in s.select("1.4", rate=0.5).members]))
    out.append(np.array([v.genes for v in s.mate(["2", "4"], by_gene=True).members]))
    return out


@SETTINGS
@given(st.integers(0, 2**63 - 1))
def test_groups_stay_mirrored_through_every_operator(seed):
    s = new_session(seed)
    for block in run_operations(s):
        for genes in block:
            assert s.spec.check_mirrored(genes) == []
            assert np.all(genes >= s.spec.lower) and np.all(genes <= s.spec.upper)


@SETTINGS
@given(st.integers(0, 2**63 - 1))
def test_same_seed_and_operations_give_the_same_variants(seed):
    a, b = run_operations(new_session(seed)), run_operations(new_session(seed))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    c = run_operations(new_session(seed + 1 if seed < 2**63 - 1 else 0))
    assert not np.array_equal(a[0], c[0])


def test_every_variant_keeps_its_parents_operator_and_settings():
    s = new_session(3)
    run_operations(s)
    steered = s.generation(2)
    assert steered.operator == "steer" and steered.origin.parents == ("1.0", "1.2", "1.5")
    assert steered.settings["ranks"] == [{"variant": "1.2", "weight": 0.8}, {"variant": "1.5", "weight": -0.4}]
    assert all(v.parents == ("2.0",) and v.operator == "mutate" for v in steered.variants)
    mated = s.generation(4)
    assert mated.parent == 2 and mated.variants[0].operator == "mate-average"
    assert mated.variants[0].parents == ("2.1", "2.7") and mated.settings["weights"] == [2.0, 1.0]
    assert s.generation(3).parent == 2  # the undone generation stays in the tree
    assert s.generation(5).origin.parents == ("1.4",) and np.array_equal(s.generation(5).origin.genes,
                                                                           s.variant("1.4").genes)


def test_a_session_round_trips_through_its_documents():
    s = new_session(5)
    run_operations(s)
    back = Session.from_header(s.header(), [g.to_dict() for g in s.generations], s.head)
    assert back.head == s.head and back.spec == s.spec
    for g, h in zip(s.generations, back.generations):
        assert all(np.array_equal(x.genes, y.genes) and x.parents == y.parents for x, y in zip(g.members, h.members))
    assert np.array_equal(back.mutate().variants[0].genes, new_session_after(s).mutate().variants[0].genes)


def new_session_after(s: Session) -> Session:
    return Session.from_header(s.header(), [g.to_dict() for g in s.generations], s.head)


def test_undo_returns_to_any_earlier_generation_and_refuses_past_the_start():
    s = new_session(2)
    run_operations(s)
    assert s.undo(1).number == 1 and s.head == 1
    assert s.undo().number == 0
    with pytest.raises(ValidationError, match="session t: generation 0 is the start; nothing to undo"):
        s.undo()


def test_values_write_genes_into_their_array_elements():
    s = new_session(2)
    genes = np.array([0.1, -0.1, 0.2, -0.2, 0.3, -0.3, 1.4])
    values = s.values(genes)
    assert np.array_equal(values["m.a"], [0.1, 0.2, 0.3, -0.1, -0.2, -0.3]) and values["m.s"] == 1.4


def test_resampling_redraws_variants_that_break_a_constraint():
    spec = spec_from_dict({"genes": [{"path": "m.s", "scale": 1.0, "bounds": [0, 2]}], "verdicts": ["m.s"],
                           "constraints": ["m.s <= 1.2"], "on_violation": "resample", "max_resamples": 50})
    s = Session("t", 9, spec, {"m.s": 1.0}, 0)

    def check(batch):  # noqa: ANN001, ANN202
        return [judge(spec, 0, {"m.s": float(g[0])}, {"m.s": ""}) for g in batch]

    gen = s.start(rate=1.0, check=check)
    assert all(v.verdict.ok and v.genes[0] <= 1.2 for v in gen.members)
    assert sum(v.resamples for v in gen.variants) > 0


def test_mark_policy_keeps_variants_that_break_a_constraint_marked():
    spec = spec_from_dict({"genes": [{"path": "c.x", "scale": 10.0, "bounds": [0, 100]}],
                           "constraints": ["c.x <= 55 EUR"]})
    s = Session("t", 4, spec, {"c.x": 50.0}, 0)
    gen = s.start(check=lambda b: [judge(spec, 0, {"c.x": float(g[0])}, {"c.x": "EUR"}) for g in b])
    broken = [v for v in gen.variants if v.genes[0] > 55]
    assert broken and all(v.verdict.broken == ("c.x <= 55 EUR",) for v in broken)
    assert all(v.verdict.ok for v in gen.variants if v.genes[0] <= 55)


def test_constraints_convert_units():
    spec = spec_from_dict({"genes": [{"path": "g.h", "scale": 1, "bounds": [0, 1]}],
                           "constraints": ["g.h >= 25 mm"]})
    assert judge(spec, 0, {"g.h": 0.03}, {"g.h": "m"}).ok
    assert not judge(spec, 0, {"g.h": 0.02}, {"g.h": "m"}).ok


def test_a_bad_spec_lists_every_problem_naming_the_gene():
    with pytest.raises(ValidationError) as err:
        spec_from_dict({"name": "bad", "groups": {"p": {"mirrored": True}},
                        "genes": [{"path": "m.a[0]", "scale": 0.1, "bounds": [-1, 1], "group": "p"},
                                  {"path": "m.a[1]", "scale": 0.2, "bounds": [-1, 1], "group": "p", "sign": -1},
                                  {"path": "m.b", "scale": -1, "bounds": [2, 1]}]})
    assert err.value.problems == [
        "bad: genes[2] m.b: scale -1.0 is not a finite number >= 0",
        "bad: genes[2] m.b: bounds [2.0, 1.0] are not finite with minimum <= maximum",
        "bad: mirrored group p: m.a[1] must have the scale 0.1 and bounds [-1, 1] of m.a[0] mirrored by its sign",
    ]


def test_a_session_refuses_a_start_that_is_not_mirrored():
    s = Session("t", 1, mirrored_spec(1), {"m.a": np.array([0.1, 0.1]), "m.s": 1.0}, 0)
    with pytest.raises(ValidationError, match=r"m.a\[1\]: 0.1 is not the mirror image -0.1 of m.a\[0\]"):
        s.start()


# The shipped door spec (styling handles, fixed shut lines and sill): tests/unit/test_evolution_designers.py.


def test_the_phenotype_glb_reads_back_as_the_sampled_surface():
    import io

    import trimesh

    from loom.models.evolution._phenotype import glb_bytes
    from loom.models.form import DoorForm
    from loom.models.form._gltf import model_from_gltf

    geo = DoorForm().geometry()
    samples = geo.sample_batch(np.random.default_rng(0).uniform(-0.02, 0.02, (1, 60)))[0].reshape(-1, 3)
    data = glb_bytes(samples, geo.faces.astype(np.uint32).tobytes(), name="0.1")
    mesh = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)
    assert np.array_equal(mesh.faces, geo.faces)
    assert np.allclose(model_from_gltf(mesh.vertices), samples, atol=1e-6)  # glTF is Y-up (docs/meshes.md)
