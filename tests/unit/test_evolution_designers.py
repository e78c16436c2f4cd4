"""Evolution for designers (issue 12): styling handles, locks, mutation at high rates, constraints that steer,
population sizes, any phenotype model, and the demo's contact sheet.  No network: sessions directly, and the
workbench over fake projects (an in-process DoorForm's or Vase's interface)."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from loom import ValidationError
from loom.models.evolution import (
    MAX_COUNT,
    DryRun,
    GeneSpec,
    ResamplesExhausted,
    Session,
    Verdict,
    Workbench,
    load_spec,
    mutate,
    reflect,
    sheet_side,
    spec_from_dict,
)
from loom.models.evolution._spec import matches
from loom.models.form._gltf import model_from_gltf

ROOT = Path(__file__).resolve().parents[2]
GENES = ROOT / "examples" / "door" / "genes.yaml"
ARCHETYPE = ROOT / "examples" / "door" / "genes-archetype.yaml"
PROJECT = ROOT / "examples" / "door" / "project.yaml"
SETTINGS = settings(max_examples=50, deadline=None)


def lattice_shape() -> tuple[int, int, int]:
    """The door project's lattice shape, from its project file."""
    form = yaml.safe_load(PROJECT.read_text())["models"]["form"]
    return tuple(form.get("options", {}).get("lattice_shape", (5, 2, 2)))


def door_session(seed: int = 3, spec: GeneSpec | None = None) -> Session:
    spec = spec or load_spec(GENES)
    return Session("door", seed, spec, {"form.lattice": np.zeros((*lattice_shape(), 3)), "form.b_pillar_scale": 1.0},
                   0)


def every_operator(s: Session, rounds: int = 1) -> list[list[np.ndarray]]:
    """Generations by every operator, ``rounds`` times each: the gene vectors of each generation's members."""
    out = []
    if not s.generations:
        out.append([v.genes for v in s.start(rate=2.5).members])
    for _ in range(rounds):
        out.append([v.genes for v in s.mutate(rate=5.0).members])
    for _ in range(rounds):
        out.append([v.genes for v in s.steer([(2, 0.8), (5, -0.4)]).members])
    for _ in range(rounds):
        out.append([v.genes for v in s.select("3").members])
    for _ in range(rounds):
        out.append([v.genes for v in s.mate(["1", "4", "6"]).members])
    for _ in range(rounds):
        out.append([v.genes for v in s.mate(["2", "5"], by_gene=True).members])
    for _ in range(rounds):
        out.append([v.genes for v in s.mate(["1", "2"], mode="average", weights=[2, 1]).members])
        s.select("1")  # mating by averaging has one child: select it to carry on with eight
    return out


# -- styling handles and the shipped spec -----------------------------------------------------------------------------
def test_the_shipped_spec_has_the_styling_handles_no_mirroring_and_fixes_the_shut_lines_and_sill():
    spec = load_spec(GENES)
    handles = [g.path for g in spec.genes if g.is_handle]
    assert handles == ["beltline_wedge", "roof_crown", "tumblehome", "tuck_under", "a_pillar_rake"]
    assert [g.name for g in spec.genes if g.parameter == "form.b_pillar_scale"] == ["b_pillar_height"]
    assert not any(spec.groups.values())  # nothing mirrored front to back
    l, m, n = lattice_shape()
    fixed = {(i, j, k) for i in range(l) for j in range(m) for k in range(n) if i in (0, l - 1) or k == 0}
    for i, j, k in np.ndindex(l, m, n):
        for c in range(3):
            path = f"form.lattice[{i},{j},{k},{c}]"
            assert any(matches(f, path) for f in spec.fixed) == ((i, j, k) in fixed), path
    free = {g.index for g in spec.genes if g.parameter == "form.lattice" and not g.is_handle}
    assert free == {(i, j, k, c) for i in range(l) for j in range(m) for k in range(n) for c in range(3)
                    if (i, j, k) not in fixed}
    # the handles move only free nodes, both layers alike
    for g in spec.genes:
        for path, _ in g.moves:
            i, j, k, _c = (int(x) for x in path[path.index("[") + 1:-1].split(","))
            assert (i, j, k) not in fixed, (g.path, path)
        layers = {}
        for path, w in g.moves:
            i, j, k, c = (int(x) for x in path[path.index("[") + 1:-1].split(","))
            layers.setdefault((i, k, c), set()).add((j, w))
        assert all({j for j, _ in v} == set(range(m)) and len({w for _, w in v}) == 1 for v in layers.values())


def test_a_handle_moves_its_nodes_by_weight_times_its_value_on_top_of_their_own_genes():
    spec = load_spec(GENES)
    s = door_session(spec=spec)
    genes = s.start_genes()
    assert np.all(genes[[k for k, g in enumerate(spec.genes) if g.is_handle]] == 0.0)
    k_wedge = spec.resolve(["beltline_wedge"])[0]
    k_node = spec.resolve(["form.lattice[2,0,1,2]"])[0]
    genes[k_wedge], genes[k_node] = 0.04, 0.01
    lat = s.values(genes)["form.lattice"]
    wedge = dict(spec.genes[k_wedge].moves)
    assert lat[2, 0, 1, 2] == pytest.approx(0.01 + wedge["form.lattice[2,0,1,2]"] * 0.04)
    assert lat[3, 1, 1, 2] == pytest.approx(wedge["form.lattice[3,1,1,2]"] * 0.04)
    assert wedge["form.lattice[1,0,1,2]"] < wedge["form.lattice[2,0,1,2]"] < wedge["form.lattice[3,0,1,2]"]
    assert np.count_nonzero(lat) == len(wedge)  # nothing else moved


@SETTINGS
@given(st.integers(0, 2**63 - 1))
def test_shut_line_and_sill_nodes_never_move_in_a_seeded_session_of_every_operator(seed):
    s = door_session(seed)
    l, _, _ = lattice_shape()
    for generation in every_operator(s):
        for genes in generation:
            lat = s.values(genes)["form.lattice"]
            assert np.all(lat[0] == 0.0) and np.all(lat[l - 1] == 0.0) and np.all(lat[:, :, 0] == 0.0)


def test_a_spec_refuses_genes_on_fixed_elements_and_bad_handles_naming_them():
    with pytest.raises(ValidationError) as caught:
        spec_from_dict({"name": "s", "fixed": ["form.lattice[0,*,*,*]", "form.lattice[x]"],
                        "genes": [{"path": "form.lattice[0,1,1,2]", "scale": 0.01, "bounds": [-1, 1]},
                                  {"name": "wedge", "scale": 0.01, "bounds": [0.01, 0.02],
                                   "moves": {"form.lattice[0,0,1,2]": 1.0}},
                                  {"name": "bad.name", "scale": 0.01, "bounds": [-1, 1],
                                   "moves": {"form.lattice[1,0,1,2]": 1}}],
                        "set": {"form.shape": "archetype", "form.lattice[1,0,0,0]": 1.0}})
    text = "\n".join(caught.value.problems)
    assert "s: genes[0] form.lattice[0,1,1,2]: form.lattice[0,1,1,2], which is fixed (fixed: form.lattice[0,*,*,*])" in text
    assert "genes[1] wedge: moves form.lattice[0,0,1,2], which is fixed" in text
    assert "genes[1] wedge: a styling handle starts at 0, so its bounds [0.01, 0.02] must contain 0" in text
    assert "genes[2] bad.name: a styling handle's name is a word" in text
    assert "fixed: 'form.lattice[x]' is not model.parameter" in text
    assert "set: form.lattice[1,0,0,0]: sets whole parameters, not elements" in text
    with pytest.raises(ValidationError, match=r"genes\[0\] w: the weights of moves must be numbers"):
        spec_from_dict({"genes": [{"name": "w", "scale": 0.01, "bounds": [-1, 1], "moves": {"form.b": "much"}}]})


# -- locks ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("names", [["beltline_wedge"], ["b_pillar_height", "form.lattice[2,1,2,1]", "tumblehome"]])
def test_a_locked_group_stays_identical_over_five_generations_of_every_operator(names):
    s = door_session(5)
    s.start(rate=2.5)
    s.mutate(rate=3.0)  # the locked genes move away from their start first
    before = s.current.origin.genes.copy()
    locked = s.lock(names)
    assert locked == tuple(s.spec.resolve(names))
    idx = list(locked)
    moved_others = False
    for generation in every_operator(s, rounds=5):
        for genes in generation:
            assert np.array_equal(genes[idx], before[idx])
            moved_others |= not np.array_equal(np.delete(genes, idx), np.delete(before, idx))
    assert moved_others  # the operators did run
    # unlocked, they move again
    s.lock([], unlock=names)
    assert s.locked == ()
    assert any(not np.array_equal(v.genes[idx], before[idx]) for v in s.mutate(rate=2.0).variants)


def test_locks_refuse_unknown_names_and_change_nothing():
    s = door_session()
    s.start()
    s.lock(["roof_crown"])
    with pytest.raises(ValidationError) as caught:
        s.lock(["beltline", "roof-crown"])
    assert caught.value.problems == ["door-styling: no gene or group named 'beltline'",
                                     "door-styling: no gene or group named 'roof-crown'"]
    assert s.locked_names == ["roof_crown"]


def test_locks_persist_in_the_session_document():
    s = door_session()
    s.start()
    s.lock(["tuck_under", "a_pillar_rake"])
    again = Session.from_header(s.header(), [g.to_dict() for g in s.generations], s.head)
    assert again.locked == s.locked and again.locked_names == ["tuck_under", "a_pillar_rake"]


# -- mutation at high rates ------------------------------------------------------------------------------------------
finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def genes_in_bounds(draw, size=st.integers(20, 80)):  # noqa: ANN001, ANN201
    n = draw(size)
    lo = np.array(draw(st.lists(finite, min_size=n, max_size=n)))
    width = np.array(draw(st.lists(st.floats(0.01, 5.0), min_size=n, max_size=n)))
    t = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)))
    # V_scale a share of the range, as a spec gives it (the door's: 0.03 of 0.16, 0.19)
    share = np.array(draw(st.lists(st.floats(0.05, 0.5), min_size=n, max_size=n)))
    return lo + t * width, share * width, lo, lo + width


@SETTINGS
@given(genes_in_bounds(), st.floats(5.0, 20.0), st.integers(0, 2**32 - 1))
def test_after_a_high_rate_mutation_few_genes_are_on_a_bound(g, rate, seed):
    centre, scale, lo, hi = g
    out = mutate(centre, scale, lo, hi, rate=rate, rng=np.random.default_rng(seed), count=8)
    assert np.all(out >= lo) and np.all(out <= hi)
    on_bound = (out == lo) | (out == hi)
    assert on_bound.mean() <= 0.01  # clipping put a share 1 - 1 / (rate * share) of those that stepped out there
    # and they spread over the range: every gene's eight values are not all within a tenth of it
    assert np.mean(np.ptp(out, axis=0) > 0.1 * (hi - lo)) > 0.5


@SETTINGS
@given(genes_in_bounds(st.integers(1, 30)), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1))
def test_a_step_that_stays_inside_the_bounds_is_equation_3_1_exactly(g, rate, seed):
    centre, scale, lo, hi = g
    rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
    out = mutate(centre, scale, lo, hi, rate=rate, rng=rng_a, count=8)
    eq31 = centre[None] + rate * rng_b.uniform(-1.0, 1.0, size=(8, centre.size)) * scale[None]
    inside = (eq31 >= lo) & (eq31 <= hi)
    assert np.array_equal(out[inside], eq31[inside])
    # a step past a bound comes back as far inside it
    past_hi = eq31 > hi
    assert np.allclose(out[past_hi], (2 * hi - eq31)[past_hi] if np.all((2 * hi - eq31)[past_hi] >= lo[None].repeat(
        8, 0)[past_hi]) else out[past_hi])


@SETTINGS
@given(st.lists(st.floats(-50.0, 50.0), min_size=1, max_size=40), st.floats(-3.0, 3.0), st.floats(0.0, 4.0))
def test_reflection_is_odd_so_mirrored_genes_stay_exact_mirror_images(xs, lo, width):
    x = np.array(xs)
    a = reflect(x, np.full_like(x, lo), np.full_like(x, lo + width))
    b = reflect(-x, np.full_like(x, -(lo + width)), np.full_like(x, -lo))
    assert np.array_equal(a, -b)
    assert np.all(a >= lo) and np.all(a <= lo + width)


def test_at_rate_10_the_door_genes_do_not_pile_up_on_their_bounds():
    """The issue's session: at rate 10, 34-49 of 56 lattice genes and the B-pillar sat on a bound."""
    s = door_session(10)
    gen = s.start(rate=10.0)
    genes = np.array([v.genes for v in gen.variants])
    spec = s.spec
    ranged = spec.upper > spec.lower
    on = ((genes == spec.lower) | (genes == spec.upper))[:, ranged]
    assert on.sum() == 0
    bone = spec.resolve(["b_pillar_height"])[0]
    assert len(set(np.round(genes[:, bone], 3))) == 8 and np.ptp(genes[:, bone]) > 0.2


# -- constraints that steer -------------------------------------------------------------------------------------------
def bone_checker(spec: GeneSpec, limit: float, calls: list[int] | None = None):  # noqa: ANN201
    """A dry run that reports the bone scale: the variant passes if it is at most ``limit``."""
    k = spec.resolve(["b_pillar_height"])[0]

    def check(batch: Sequence[np.ndarray]) -> list[Verdict]:
        if calls is not None:
            calls.append(len(batch))
        return [Verdict(0, {"form.b_pillar_scale": float(g[k])}, {}, "",
                        () if g[k] <= limit else (f"form.b_pillar_scale <= {limit}",)) for g in batch]
    return check


def test_steering_with_constraints_backs_off_along_the_direction_until_the_origin_passes():
    spec = spec_from_dict({**yaml.safe_load(GENES.read_text()), "constraints": ["form.b_pillar_scale <= 1.1"]})
    s = door_session(1, spec)
    head = s.start(rate=1.0)
    k = spec.resolve(["b_pillar_height"])[0]
    tallest = int(np.argmax([v.genes[k] for v in head.variants])) + 1
    assert head.variants[tallest - 1].genes[k] > 1.0
    unguarded = door_session(1, spec)
    unguarded.start(rate=1.0)
    free = unguarded.steer([(tallest, 3.0)])
    assert free.origin.genes[k] > 1.1  # three times the step overshoots the constraint
    gen = s.steer([(tallest, 3.0)], guard=bone_checker(spec, 1.1))
    f = gen.settings["backoff"]
    # the first of 1, 1/2, 1/4, ... that passes, along V_dir
    expected = next(0.5 ** n for n in range(7) if np.clip(head.origin.genes + 0.5 ** n * free.direction,
                                                          spec.lower, spec.upper)[k] <= 1.1)
    assert f == expected < 1.0 and gen.settings["backoff_passed"] is True
    assert np.allclose(gen.origin.genes, np.clip(head.origin.genes + f * free.direction, spec.lower, spec.upper))
    assert np.allclose(gen.direction, f * free.direction)
    assert gen.origin.verdict is not None and gen.origin.verdict.ok


def test_steering_stays_at_the_origin_when_no_step_along_the_direction_passes():
    spec = spec_from_dict({**yaml.safe_load(GENES.read_text()), "constraints": ["form.b_pillar_scale <= 0.5"]})
    s = door_session(1, spec)
    head = s.start()
    gen = s.steer([(1, 1.0)], guard=bone_checker(spec, 0.5))
    assert gen.settings["backoff"] == 0.0 and gen.settings["backoff_passed"] is False
    assert np.array_equal(gen.origin.genes, head.origin.genes) and not gen.origin.verdict.ok


def test_resample_makes_a_generation_only_of_passing_variants():
    spec = spec_from_dict({**yaml.safe_load(GENES.read_text()), "on_violation": "resample", "max_resamples": 20,
                           "constraints": ["form.b_pillar_scale <= 1.0"]})
    s = door_session(4, spec)
    calls: list[int] = []
    gen = s.start(rate=1.0, check=bone_checker(spec, 1.0, calls))
    assert all(v.verdict.ok for v in gen.members) and any(v.resamples for v in gen.variants)
    assert calls[0] == 8 and all(n <= 8 for n in calls[1:])  # a round of redraws is one batch of dry runs


def test_resample_refuses_with_a_report_after_its_attempts_and_makes_no_generation():
    spec = spec_from_dict({**yaml.safe_load(GENES.read_text()), "on_violation": "resample", "max_resamples": 3,
                           "constraints": ["form.b_pillar_scale <= 0.5"]})
    s = door_session(4, spec)
    s.start(rate=1.0)
    calls: list[int] = []
    with pytest.raises(ResamplesExhausted, match=r"8 of 8 variants still fail after 3 resamples each"):
        s.mutate(check=bone_checker(spec, 0.5, calls))
    assert len(s.generations) == 1 and s.head == 0 and len(calls) == 4


def test_after_mating_every_parent_is_shown_at_the_centre():
    s = door_session(2)
    s.start(rate=2.0)
    gen = s.mate(["2", "5", "0.7"])
    assert [v.id for v in gen.centre] == ["1.0", "0.5", "0.7"]
    assert gen.origin.parents == ("0.2",) and np.array_equal(gen.origin.genes, s.variant("0.2").genes)
    assert [v.id for v in s.mutate().centre] == ["2.0"]  # other operators: the origin alone
    again = Session.from_header(s.header(), [g.to_dict() for g in s.generations], s.head)
    assert [v.id for v in again.generation(1).centre] == ["1.0", "0.5", "0.7"]


# -- population sizes --------------------------------------------------------------------------------------------------
def test_population_sizes_run_from_1_to_24_and_the_sheet_grows():
    assert MAX_COUNT == 24
    assert [sheet_side(n) for n in (1, 8, 9, 15, 16, 24)] == [3, 3, 4, 4, 5, 5]
    s = door_session()
    assert len(s.start(count=24).variants) == 24
    assert len(s.mutate(count=1).variants) == 1
    assert len(s.mutate().variants) == 8  # the default
    for bad in (0, 25):
        with pytest.raises(ValidationError, match=rf"variant count {bad} is not between 1 and 24"):
            s.mutate(count=bad)


# -- through the workbench: fake projects -------------------------------------------------------------------------------
class FakeNetwork:
    """A project of one in-process model at its defaults (``values`` override them); dry runs report the
    verdict paths the test gives by ``report``."""

    def __init__(self, model: Any, name: str, run: str, values: Mapping[str, Any] | None = None,
                 report: Any = None) -> None:
        self.interface = model.interface
        self.name, self.run = name, run
        self.values = dict(values or {})
        self.report = report

    def interfaces(self):  # noqa: ANN201
        free = [f"{self.name}.{p.name}" for p in self.interface.inputs]
        return {self.name: self.interface}, free, {self.name: self.run}

    def read(self, paths: Sequence[str]) -> tuple[int, dict[str, Any]]:
        return 0, {p: self.values.get(p, self.interface[p.split(".", 1)[1]].default) for p in paths}

    def dry_run(self, change_sets: Sequence[Mapping[str, Any]], paths: Sequence[str]) -> list[DryRun]:
        return [DryRun(0, self.report(c) if self.report else {}, {}) for c in change_sets]

    def commit(self, changes: Mapping[str, Any], *, author: str, message: str) -> int:
        return 0


class MemoryStore:
    """A SessionStore in memory."""

    def __init__(self) -> None:
        self.headers: dict[str, Session] = {}
        self.logged: list[tuple[str, str, Mapping[str, Any]]] = []

    def save_header(self, session: Session) -> None:
        self.headers[session.id] = session

    def save_generation(self, session_id: str, generation: Any) -> None:
        pass

    def set_head(self, session_id: str, head: int) -> None:
        pass

    def log(self, session_id: str, operation: str, settings: Mapping[str, Any]) -> None:
        self.logged.append((session_id, operation, settings))

    def record(self, session_id, generation, head, operation, settings) -> None:  # noqa: ANN001
        self.log(session_id, operation, settings)

    def load(self, session_id: str) -> Session:
        return self.headers[session_id]


def form_only(path: Path) -> GeneSpec:
    """A spec file without its verdicts and constraints: the fake project has the form alone."""
    data = yaml.safe_load(path.read_text())
    data.pop("verdicts", None)
    data.pop("constraints", None)
    return spec_from_dict(data)


def door_workbench(tmp_path: Path, values: Mapping[str, Any] | None = None) -> Workbench:
    from loom.models.form import DoorForm

    network = FakeNetwork(DoorForm(lattice_shape=lattice_shape()), "form", "loom.models.form:DoorForm", values)
    return Workbench(network, MemoryStore(), scratch_dir=tmp_path)


def test_a_second_non_door_model_evolves_and_expresses_its_artifacts(tmp_path):
    import trimesh

    from tests.unit.evolution_models import SEGMENTS, Vase

    network = FakeNetwork(Vase(), "vase", "tests.unit.evolution_models:Vase",
                          report=lambda c: {"vase.radii": np.asarray(c["vase.radii"]).tolist()})
    bench = Workbench(network, MemoryStore(), scratch_dir=tmp_path)
    spec = spec_from_dict({"name": "vase", "phenotype": "vase", "verdicts": ["vase.volume"],
                           "genes": [{"path": f"vase.radii[{i}]", "scale": 0.02, "bounds": [0.02, 0.2]}
                                     for i in range(4)] + [{"name": "flare", "scale": 0.01, "bounds": [-0.03, 0.03],
                                                            "moves": {"vase.radii[3]": 1.0, "vase.radii[2]": 0.5}}]})
    s = bench.start(spec, seed=9, rate=2.0)
    assert bench.artifact_media_types(s.id) == ("model/gltf-binary",)
    gen = bench.steer(s.id, [(3, 0.5)])
    _, phenotypes = bench.express(s.id, media_types=["model/gltf-binary"])
    assert len(phenotypes) == 9
    for p in phenotypes:
        radii = np.asarray(p.values["vase.radii"])
        mesh = trimesh.load(io.BytesIO(p.artifacts[0].data), file_type="glb", process=False)
        mesh = next(iter(mesh.geometry.values()))
        model = model_from_gltf(np.asarray(mesh.vertices))  # glTF is Y-up: back in the model's frame (Z up)
        ring = np.linalg.norm(model[:, :2], axis=1).reshape(4, SEGMENTS)
        assert np.allclose(ring, radii[:, None], atol=1e-6)  # float32 in the GLB
    assert len({tuple(np.round(p.values["vase.radii"], 9)) for p in phenotypes}) == 9
    assert gen.origin.parents[0] == "0.0"
    with pytest.raises(ValidationError, match="draws sampled surfaces of a form model"):
        bench.contact_sheet(s.id)
    # ExportVariant of a model other than the form: its own artifact of that format, nothing else
    v, blob = bench.export(s.id, "1.4", format="glb")
    vertices = model_from_gltf(np.asarray(next(iter(trimesh.load(io.BytesIO(blob.data), file_type="glb",
                                                                 process=False).geometry.values())).vertices))
    ring = np.linalg.norm(vertices[:, :2], axis=1).reshape(4, SEGMENTS)
    assert v.id == "1.4" and np.allclose(ring, np.asarray(s.values(v.genes)["vase.radii"])[:, None], atol=1e-6)
    with pytest.raises(ValidationError, match=r"format: the phenotype model vase makes no model/stl \(it makes "
                                              r"model/gltf-binary\)"):
        bench.export(s.id, "1.4", format="stl")
    with pytest.raises(ValidationError, match="printable: a printable solid is made of the form model's surface"):
        bench.export(s.id, "1.4", format="glb", printable=True)


def test_a_model_without_blob_outputs_publishes_no_phenotype(tmp_path):
    from loom.models.sellar import SellarDis1

    model = SellarDis1()
    network = FakeNetwork(model, "d1", "loom.models.sellar:SellarDis1")
    bench = Workbench(network, MemoryStore(), scratch_dir=tmp_path)
    real = next(p for p in model.interface.inputs if p.type.name == "REAL")
    spec = spec_from_dict({"name": "s", "phenotype": "d1", "genes": [
        {"path": f"d1.{real.name}", "scale": 0.1, "bounds": [real.minimum if real.minimum is not None else 0.0,
                                                              real.maximum if real.maximum is not None else 1.0]}]})
    with pytest.raises(ValidationError, match=r"phenotype model d1: publishes no phenotype \(it has no BLOB outputs"):
        bench.start(spec)


def test_the_bevel_box_spec_expresses_the_archetype(tmp_path):
    bench = door_workbench(tmp_path)
    s = bench.start(form_only(ARCHETYPE), seed=1, rate=2.0)
    bevels = [v.genes[0] for v in s.current.members]
    assert len(set(bevels)) == 9
    grids = bench.samples(s.id)
    (x0, y0, z0), (x1, y1, z1) = bench.phenotype(s).form.archetype_box
    for bevel, grid in zip(bevels, grids):
        # the archetype's face is flat at y1 and its bounding box is the door's, whatever the bevel
        assert np.allclose([grid[..., 1].max(), grid[..., 0].min(), grid[..., 0].max()], [y1, x0, x1], atol=1e-6)
    assert s.values(s.current.origin.genes)["form.shape"] == "archetype"


def thumbnail_differences(png: bytes, side: int, size: int = 48) -> np.ndarray:
    """For each pair of cells of a side x side contact sheet: the share of pixels of their thumbnails (each
    cell's picture, without its label, scaled to size x size grey levels) that differ by more than 10 %."""
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("L")
    w, h = image.size
    top = int(0.05 * h)  # the title
    cell_w, cell_h = w / side, (h - top) / side
    thumbs = []
    for r in range(side):
        for c in range(side):
            box = (int(c * cell_w), int(top + r * cell_h), int((c + 1) * cell_w), int(top + (r + 0.68) * cell_h))
            thumbs.append(np.asarray(image.crop(box).resize((size, size), Image.BILINEAR), dtype=float) / 255.0)
    t = np.array(thumbs)
    return np.array([[np.mean(np.abs(a - b) > 0.1) for b in t] for a in t])


def test_the_demo_sheet_of_the_shipped_spec_at_rate_2_5_differs_visibly_between_thumbnails(tmp_path):
    """scripts/demo.py's session: the shipped spec at rate 2.5, its seed, from the head the demo's scenario left."""
    import importlib.util

    demo_spec = importlib.util.spec_from_file_location("demo", ROOT / "scripts" / "demo.py")
    demo = importlib.util.module_from_spec(demo_spec)
    demo_spec.loader.exec_module(demo)
    scenario = yaml.safe_load((ROOT / "scenarios" / "b_pillar.yaml").read_text())
    head = {k: v for step in scenario["steps"] for k, v in (step.get("set") or {}).items()}
    bench = door_workbench(tmp_path, head)
    s = bench.start(form_only(GENES), seed=demo.EVOLUTION_SEED, rate=demo.EVOLUTION_RATE)
    png = bench.contact_sheet(s.id)
    diff = thumbnail_differences(png, 3)
    variants = [k for k in range(9) if k != 4]
    pairs = [diff[a, b] for a in variants for b in variants if a < b]
    assert min(pairs) > 0.01, np.round(diff, 3)  # every two variants differ in more than 1 % of the thumbnail
    same = thumbnail_differences(bench.contact_sheet(s.id), 3)
    assert np.all(np.diag(same) == 0.0)


# -- the contract: additive fields and LockGenes ---------------------------------------------------------------------
def test_the_contract_carries_handles_fixed_set_locks_parents_and_backoff(tmp_path):
    from loom.evolution.v1 import evolution_pb2 as epb
    from loom.services.evolution import EvolutionServicer, SqliteSessionStore
    from loom.services.evolution._servicer import spec_from_pb, spec_to_pb
    from tests.unit.evolution_fakes import Aborted, Context

    spec = form_only(GENES)
    archetype = form_only(ARCHETYPE)
    for s in (spec, archetype):
        assert spec_from_pb(spec_to_pb(s)).to_dict() == s.to_dict()  # every field through the wire and back
    store = SqliteSessionStore.in_folder(tmp_path)
    servicer = EvolutionServicer(door_workbench(tmp_path))
    servicer.workbench.store = store
    started = servicer.StartSession(epb.StartSessionRequest(spec=spec_to_pb(spec), seed=4, variant_count=24), Context())
    sid = started.session.session_id
    assert len(started.generation.variants) == 24 and len(started.session.spec.genes[0].moves) == 6
    assert list(started.session.spec.fixed) == list(spec.fixed)
    locked = servicer.LockGenes(epb.LockGenesRequest(session_id=sid, lock=["beltline_wedge", "roof_crown"],
                                                     unlock=["roof_crown"]), Context()).session
    assert list(locked.locked_genes) == ["beltline_wedge"]
    with pytest.raises(Aborted, match="no gene or group named 'nope'"):
        servicer.LockGenes(epb.LockGenesRequest(session_id=sid, lock=["nope"]), Context())
    mated = servicer.MateVariants(epb.MateVariantsRequest(session_id=sid, parents=["3", "17"]), Context()).generation
    assert [v.variant_id for v in mated.parents] == ["1.0", "0.17"] and len(mated.variants) == 8
    k = spec.resolve(["beltline_wedge"])[0]
    assert all(v.genes[k] == started.generation.origin.genes[k] for v in mated.variants)
    # a restart reads the locks back from the store
    again = EvolutionServicer(door_workbench(tmp_path))
    again.workbench.store = store
    got = again.GetSession(epb.GetSessionRequest(session_id=sid), Context())
    assert list(got.session.locked_genes) == ["beltline_wedge"] and len(got.generation.parents) == 2
    sheet = servicer.RenderContactSheet(epb.RenderContactSheetRequest(session_id=sid, generation=0), Context())
    from PIL import Image

    width, height = Image.open(io.BytesIO(sheet.image.data)).size
    assert width == 5 * 340  # 24 variants: a 5 x 5 sheet, 3.4 in a cell at 100 dpi
    store.close()
