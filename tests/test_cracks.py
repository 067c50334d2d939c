"""Cracks at every scale (issue 14): closed CAD-like meshes whose T-junctions are closed by exactly
degenerate slivers (plus coplanar overlaps, duplicated faces, zero-area triangles), placed at
offsets of 1e2 ... 1e6 extents and scales of 1e-6 ... 1e6, and rays from inside at the T-junction
vertices and split edges. Every ray from inside a closed mesh must hit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from properties import hard_case_strategies as hs
from properties import hard_cases as hc

# ----------------------------------------------------------------------------- the generator


@pytest.mark.parametrize("seed", range(40))
def test_cad_meshes_are_closed_and_their_tjunction_vertices_lie_exactly_on_the_split_edges(seed):
    cells = [(1, 1, 1), (2, 2, 1), (4, 4, 4), (2, 3, 2)][seed % 4]
    m = hc.cad_mesh(seed, cells=cells, tjunctions=6, overlaps=1, duplicates=1, zero_area=1,
                    skew=seed % 2 == 1 and max(cells[0], cells[2]) <= 2)
    assert hc.edge_balance(m.faces)[0].size == 0
    assert len(m.tjunctions) >= 3 and (m.feature == hc.CAD_FEATURE["sliver"]).sum() >= len(m.tjunctions)
    for placement in hc.PLACEMENTS:
        v = hc.place(m.vertices, placement, lattice=True)
        assert np.array_equal(hc.as_dtype(v), v)
        a, b, mid = (v[m.tjunctions[:, i]] for i in range(3))
        # exactly collinear and strictly between (the float64 arithmetic is exact on these floats)
        cross = np.cross(b - a, mid - a)
        assert not cross.any(), placement
        s = np.einsum("ij,ij->i", mid - a, b - a) / np.einsum("ij,ij->i", b - a, b - a)
        assert np.all((s > 0) & (s < 1)), placement
        slivers = v[m.faces[m.feature == hc.CAD_FEATURE["sliver"]]]
        assert not np.cross(slivers[:, 1] - slivers[:, 0], slivers[:, 2] - slivers[:, 0]).any()


def test_cad_mesh_winding_number_is_one_inside_and_zero_outside():
    m = hc.cad_mesh(3, cells=(2, 2, 2), tjunctions=6, overlaps=1, duplicates=1, zero_area=1)
    v = hc.place(m.vertices, "offset-1e4", lattice=True)
    inside = hc.interior_points(v, m.faces, 64, seed=0)
    assert np.allclose(hc.winding_numbers(v, m.faces, inside), 1, atol=1e-9)
    lo, hi = v.min(0), v.max(0)
    outside = np.concatenate([lo - (hi - lo) * 0.5, hi + (hi - lo) * 0.5])[None]
    assert np.allclose(hc.winding_numbers(v, m.faces, outside), 0, atol=1e-9)


def test_edge_balance_finds_an_open_tjunction():
    m = hc.cad_mesh(0, cells=(1, 1, 1), tjunctions=1, overlaps=0, duplicates=0, zero_area=0)
    keep = m.feature != hc.CAD_FEATURE["sliver"]
    edges, net = hc.edge_balance(m.faces[keep])
    assert len(edges) == 3 and set(np.abs(net)) == {1}   # a-b, a-m, m-b: the crack


def test_lattice_placement_refuses_what_float32_cannot_hold_exactly():
    with pytest.raises(ValueError, match="not exact"):
        hc.place(np.array([[0.0, 0.0, 0.0], [32.0, 1.0, 1.0]]), "offset-1e6", lattice=True)
    with pytest.raises(ValueError, match="integer"):
        hc.place(np.array([[0.5, 0.0, 0.0]]), "identity", lattice=True)
    with pytest.raises(ValueError, match="placement="):
        hc.place(np.zeros((1, 3)), "offset-1e7")


def test_tjunction_rays_are_aimed_exactly_at_the_tjunction_vertex():
    m = hc.cad_mesh(1, cells=(2, 2, 1), tjunctions=4)
    for placement in ("identity", "offset-1e4", "offset-1e6", "scale-1e-6"):
        v = hc.place(m.vertices, placement, lattice=True)
        r = hc.tjunction_rays(v, m.tjunctions, 300, seed=1,
                              origins=hc.interior_points(v, m.faces, 16, seed=2))
        at_vertex = r.kind == hc.KIND["tjunction-vertex"]
        assert at_vertex.sum() == 100 and hc.exact_aim(r, v)[at_vertex].mean() > 0.95, placement
        assert np.isin(r.target, m.tjunctions[:, 2]).all()


@settings(max_examples=25, deadline=None)
@given(hs.closed_mesh_cases(max_rays=8))
def test_property_closed_mesh_cases_are_closed_with_origins_inside(case):
    tri = case.triangles.astype(np.float64)
    v, f = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    f = f.reshape(-1, 3)
    assert hc.edge_balance(f)[0].size == 0
    assert np.allclose(hc.winding_numbers(v, f, case.origins.astype(np.float64)), 1, atol=1e-6)


# ----------------------------------------------------------------------------- the crack of issue 14

import trail  # noqa: E402
from fuzz import repro  # noqa: E402

REPRO = repro.corpus_files()[0].parent / "rays_from_inside_hit-tjunction-sliver-offset-1e4.json"

# hc.cad_mesh(2, cells=(1, 1, 1), tjunctions=1, overlaps=0, duplicates=0, zero_area=0) placed at
# "offset-1e4" (lattice=True): a cube 4 units wide at 40000, its edge (40000, 40004, 40000) -
# (40004, 40004, 40000) split on one side at (40003, 40004, 40000), the T-junction closed by the
# sliver (last row); every coordinate an integer, exact in float32
SLIVER_CUBE_1E4 = np.array([
    [[4, 0, 0], [4, 4, 0], [4, 0, 4]], [[4, 4, 0], [4, 4, 4], [4, 0, 4]],
    [[0, 0, 4], [0, 4, 4], [0, 4, 0]], [[0, 0, 4], [0, 4, 0], [0, 0, 0]],
    [[0, 4, 0], [0, 4, 4], [4, 4, 0]], [[0, 4, 4], [4, 4, 4], [4, 4, 0]],
    [[4, 0, 0], [4, 0, 4], [0, 0, 4]], [[4, 0, 0], [0, 0, 4], [0, 0, 0]],
    [[0, 0, 4], [4, 0, 4], [4, 4, 4]], [[0, 0, 4], [4, 4, 4], [0, 4, 4]],
    [[0, 4, 0], [3, 4, 0], [0, 0, 0]], [[4, 4, 0], [4, 0, 0], [0, 0, 0]],
    [[3, 4, 0], [4, 4, 0], [0, 0, 0]], [[0, 4, 0], [4, 4, 0], [3, 4, 0]],
], np.float64) + 40000.0
# the ray found: from inside (winding number 1), origin + direction == (40003, 40004, 40000)
TJUNCTION_RAY_ORIGIN = ["0x1.388016p+15", "0x1.3883c4p+15", "0x1.38800ep+15"]
TJUNCTION_RAY_DIRECTION = ["0x1.7a8p+1", "0x1.0fp+1", "-0x1.cp-6"]


def _tjunction_ray():
    o = np.array([[float.fromhex(x) for x in TJUNCTION_RAY_ORIGIN]], np.float32)
    d = np.array([[float.fromhex(x) for x in TJUNCTION_RAY_DIRECTION]], np.float32)
    return o, d


def test_pinned_ray_is_from_inside_and_aimed_exactly_at_the_tjunction_vertex():
    v, f = np.unique(SLIVER_CUBE_1E4.reshape(-1, 3), axis=0, return_inverse=True)
    f = f.reshape(-1, 3)
    assert hc.edge_balance(f)[0].size == 0
    o, d = _tjunction_ray()
    assert np.allclose(hc.winding_numbers(v, f, o.astype(np.float64)), 1, atol=1e-9)
    assert (o.astype(np.float64) + d == [40003.0, 40004.0, 40000.0]).all()
    a, b, m = SLIVER_CUBE_1E4[-1]
    assert not np.cross(b - a, m - a).any()   # the sliver: three exactly collinear vertices


def test_ray_at_the_tjunction_vertex_of_a_sliver_cube_at_1e4_extents_hits():
    """Issue 14's crack: the sliver's sheared edge functions say inside, its plane-form t was +inf
    (Ng = 0): every traversal missed until the sheared t took over there."""
    bvh = trail.build(SLIVER_CUBE_1E4.reshape(-1, 3), np.arange(42).reshape(14, 3), width=2)
    o, d = _tjunction_ray()
    for name, h in (("closest_hit", trail.closest_hit(bvh, o, d, stack_size=0)),
                    ("closest_hit_full_stack", trail.closest_hit_full_stack(bvh, o, d)),
                    ("closest_hit_brute_force", trail.closest_hit_brute_force(bvh, o, d))):
        assert int(h.prim[0]) >= 0 and np.isfinite(h.t[0]) and h.t[0] > 0, f"{name} misses"

# (the repro file itself is replayed with the whole corpus: tests/test_fuzz.py)


# ----------------------------------------------------------------------------- the theorem

from properties import theorems as T  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(hs.closed_mesh_cases(max_rays=16))
def test_theorem_rays_from_inside_hit(case):
    judged = T.rays_from_inside_hit(case)["judged"]
    # exactly once (issue 23), on the same cases and compiled programs: the all-hits count's
    # parity is the winding number's, on every ray judged above and any from outside (its
    # failure is shown in test_properties.test_hard_case_theorem_fails_for_the_non_watertight_test,
    # the same check)
    assert T.all_hits_parity(case)["judged"] >= judged


def test_theorem_rays_from_inside_hit_judges_the_repro_and_skips_an_open_mesh():
    case = repro.load(REPRO)
    assert T.rays_from_inside_hit(case) == {"judged": 1}
    tri = np.asarray(case.triangles, np.float64)
    sliver = np.flatnonzero(np.all(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) == 0, axis=1))
    assert sliver.size == 1
    import dataclasses
    opened = dataclasses.replace(case, triangles=np.delete(case.triangles, sliver, axis=0))
    assert T._closed_mesh(opened.triangles)[2] is False   # the T-junction is a crack now


def test_theorem_rays_from_inside_hit_fails_for_the_non_watertight_test():
    """The property can fail: Moller-Trumbore lets rays at the T-junction vertices and split
    edges of a CAD mesh slip through (the brute force, the first traversal judged, already)."""
    mesh = hs._cad_mesh_case((5, (2, 2, 1), 8, 0, 0, 0, False), "identity")
    rays = hc.tjunction_rays(mesh.vertices, mesh.mesh.tjunctions, 250, seed=3, origins=mesh.origins)
    case = hs.closed_mesh_case(mesh, rays, width=4, k=1)
    with pytest.raises(AssertionError, match="brute force misses ray"):
        T.rays_from_inside_hit(case, intersector="moller-trumbore")


# ----------------------------------------------------------------------------- the fix, directly

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from trail import intersect  # noqa: E402


def _watertight(o, d, tri):
    """(t [R, K], the triangles' box entries [R, K]) of rays o, d [R, 3] against tri [K, 3, 3]."""
    tri = jnp.asarray(tri, jnp.float32)
    lo, hi = tri.min(axis=1), tri.max(axis=1)

    @jax.jit
    @jax.vmap
    def one(o1, d1):
        ray = intersect.make_ray(o1, d1, jnp.float32(0), jnp.float32(jnp.inf))
        t = intersect.triangles(ray, tri, "watertight")[0]
        entry = intersect.box_entry(ray, lo, hi, jnp.asarray(jnp.inf, jnp.float32))[0]
        return t, entry

    return tuple(np.asarray(x) for x in one(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32)))


@pytest.mark.parametrize("placement", ["identity", "offset-1e4", "offset-1e6", "scale-1e-6", "scale-1e6"])
def test_slivers_hit_by_the_inside_test_get_a_finite_t_within_their_segment(placement):
    """Wherever the inside test accepts an exactly degenerate sliver (Ng = 0, plane form 0/0), its
    t is finite, positive from inside, not before its box entry (so culling stays conservative),
    and within the depths of its segment's end points."""
    m = hc.cad_mesh(5, cells=(2, 2, 1), tjunctions=8, overlaps=0, duplicates=0, zero_area=0)
    v = hc.place(m.vertices, placement, lattice=True)
    r = hc.tjunction_rays(v, m.tjunctions, 1500, seed=3, origins=hc.interior_points(v, m.faces, 32, seed=4))
    sl = np.flatnonzero(m.feature == hc.CAD_FEATURE["sliver"])
    tri = v[m.faces[sl]]
    t, entry = _watertight(r.origins, r.directions, tri)
    hit = np.isfinite(t)
    assert hit.sum() >= 10, "the rays should hit some slivers (the shear's rounding opens them)"
    assert np.all(t[hit] > 0) and np.all(t[hit] >= entry[hit])
    # the depth range of each sliver along the ray, in float64: t lies within it up to rounding
    rel = tri[None] - r.origins[:, None, None, :]                                  # [R, K, 3, 3]
    kz = np.argmax(np.abs(r.directions), axis=1)
    dz = r.directions[np.arange(len(r)), kz]
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = rel[np.arange(len(r)), :, :, kz] / dz[:, None, None]              # [R, K, 3]
    lo, hi = depth.min(axis=2)[hit], depth.max(axis=2)[hit]
    slack = 1e-5 * np.maximum(np.abs(lo), np.abs(hi))
    assert np.all((t[hit] >= lo - slack) & (t[hit] <= hi + slack))


def test_sheared_distance_is_a_convex_combination_of_the_depths():
    rng = np.random.default_rng(0)
    n = 4096
    E = (rng.uniform(0, 1, (3, n)) * np.exp2(rng.integers(-40, 40, (1, n)))).astype(np.float32)
    E = E * np.where(rng.random(n) < 0.5, -1, 1).astype(np.float32)            # one sign per row
    E[:, rng.random(n) < 0.2] *= np.float32(0)                                    # some zero weights
    E[0, E.sum(axis=0) == 0] = np.float32(1)
    depth = (rng.standard_normal((n, 3)) * np.exp2(rng.integers(-20, 60, (n, 1)))).astype(np.float32)
    zero = jnp.zeros((), jnp.uint32)
    det = (E[0] + E[1]) + E[2]
    t = np.asarray(jax.jit(intersect.sheared_distance)(jnp.asarray(depth), *map(jnp.asarray, E),
                                                       jnp.asarray(np.float32(1) / det), zero))
    eps = float(np.finfo(np.float32).eps)
    big = np.abs(depth).max(axis=1).astype(np.float64)
    assert np.all(np.isfinite(t))
    assert np.all(t >= depth.min(axis=1) - 10 * eps * big) and np.all(t <= depth.max(axis=1) + 10 * eps * big)


# ----------------------------------------------------------------------------- every direction (issue 28)

from hypothesis import Phase  # noqa: E402

from properties import harness  # noqa: E402


def _component_classes(r: hc.Rays):
    """Per ray: how many components are exactly +0, -0, float32-subnormal, tiny (below 1e-3 of
    |d|, not zero)."""
    d = r.directions
    zero = d == 0
    mag = np.linalg.norm(d, axis=1, keepdims=True)
    return dict(pos0=(zero & ~np.signbit(d)).sum(1), neg0=(zero & np.signbit(d)).sum(1),
                sub=((d != 0) & (np.abs(d) < np.finfo(np.float32).tiny)).sum(1),
                tiny=((d != 0) & (np.abs(d) < 1e-3 * mag)).sum(1))


@pytest.mark.parametrize("placement", ["identity", "offset-1e4", "offset-1e6", "scale-1e-6", "scale-1e6"])
def test_direction_rays_are_from_inside_in_their_class_and_share_the_targets_coordinate(placement):
    m = hc.cad_mesh(3, cells=(2, 2, 1), tjunctions=2, overlaps=1, duplicates=1, zero_area=1)
    v = hc.place(m.vertices, placement, lattice=True)
    pool = hc.interior_points(v, m.faces, 32, seed=1)
    r = hc.direction_rays(v, m.faces, 500, seed=2, origins=pool)
    assert np.array_equal(hc.as_dtype(r.origins), r.origins) and np.array_equal(hc.as_dtype(r.directions), r.directions)
    diag = np.linalg.norm(np.ptp(v, axis=0))
    assert np.allclose(hc.winding_numbers(v, m.faces, r.origins), 1, atol=1e-6)
    assert (hc.surface_distance(v, m.faces, r.origins) >= 1e-3 * diag).all()
    # a valid ray: some component a normal float (a subnormal alone reads as zero on XLA's CPU)
    assert (np.abs(r.directions) >= np.finfo(np.float32).tiny).any(axis=1).all(), placement
    c = _component_classes(r)
    kind = {name: r.kind == hc.KIND["dir-" + name] for name in hc.DIRECTION_CLASSES}
    assert all(k.sum() == 100 for k in kind.values())
    assert (c["pos0"][kind["zero"]] >= 1).all() and (c["neg0"][kind["signed-zero"]] >= 1).all()
    assert (c["sub"][kind["denormal"]] >= 1).all() and (c["tiny"][kind["tiny"]] >= 1).all()
    assert (c["pos0"] + c["neg0"])[kind["axis"]].min() == 2 and c["neg0"][kind["axis"]].sum() > 0
    e, _ = hc.edges(m.faces)
    at_vertex = v[np.minimum(r.target, len(v) - 1)]  # target: a vertex id or an edge id
    at_edge = hc.as_dtype(0.5 * (v[e[np.minimum(r.target, len(e) - 1), 0]] + v[e[np.minimum(r.target, len(e) - 1), 1]]))
    shared = np.maximum((r.origins == at_vertex).sum(axis=1), (r.origins == at_edge).sum(axis=1))
    assert (shared >= 1).mean() > 0.5, placement  # most origins moved into the target's axis plane


@pytest.mark.parametrize("mesh_name", ["box", "torus"])
def test_theorems_hold_for_every_direction_class_at_every_placement(mesh_name):
    """The direction classes (+0, -0, subnormal and tiny components, axis rays; origins sharing the
    target's coordinate) from inside a CAD mesh at every placement of PLACEMENTS (own, far,
    scaled: rays_from_inside_hit over R(k) for every culling variant, F, F+cull and the brute
    force, and the all-hits parity), and from inside a shared mesh at every placement of
    TRANSFORMS (hard_cases_bit_identical: R(k) = F = F+cull bit for bit, every ray hits; and the
    parity)."""
    if mesh_name == "box":
        for placement in hc.PLACEMENTS:
            cad = hs._cad_mesh_case((3, (2, 2, 1), 2, 1, 1, 1, False), placement)
            r = hc.direction_rays(cad.vertices, cad.mesh.faces, 60, seed=5, origins=cad.origins)
            case = hs.closed_mesh_case(cad, r, width=4, k=2)
            assert T.rays_from_inside_hit(case)["judged"] == 60, placement
            assert T.all_hits_parity(case)["judged"] == 60, placement
    for placement in hc.TRANSFORMS:
        mesh = hs._hard_mesh(mesh_name, placement)
        rays = hc.direction_rays(mesh.vertices, mesh.faces, 100, seed=1, origins=mesh.origins)
        bvh, padded = hs._hard_bvh(mesh, 4)
        case = hs.HardTraversalCase(f"{mesh_name}/{placement}", 4, 1, "none", rays, mesh, bvh, padded)
        assert T.hard_cases_bit_identical(case)["inside"] == 100, placement
        assert T.hard_cases_all_hits_parity(case)["judged"] == 100, placement


from mutants import DIRECTION_MUTANTS, TIE_MUTANTS  # noqa: E402


def _caught(strategy, check, mutant, planted, budget):
    """The examples until ``check`` fails under the planted fault, or None (derandomized)."""
    seen = [0]

    @settings(max_examples=budget, derandomize=True, database=None, phases=[Phase.generate],
              deadline=None, report_multiple_bugs=False)
    @given(strategy)
    def run(case):
        seen[0] += 1
        check(case)

    with harness.compiled_as(mutant), planted():
        try:
            run()
        except AssertionError:
            return seen[0]
    return None


def test_a_slab_that_reads_negative_zero_as_positive_is_caught_by_the_direction_classes():
    """tests/mutants.py's slab_reads_negative_zero_as_positive: the hard cases' CI property
    (test_properties.test_theorem_hard_cases_bit_identical's check) catches it on the direction
    classes within a few examples (every ray with a -0.0 component misses)."""
    mutant = "slab_reads_negative_zero_as_positive"

    def check(case):
        T.hard_cases_bit_identical(case)
        T.hard_cases_all_hits_parity(case)

    n = _caught(hs.hard_traversal_cases(families=("directions",), max_rays=16), check, mutant,
                DIRECTION_MUTANTS[mutant], 40)
    assert n is not None, f"{mutant} survived 40 examples of the direction classes"


def test_a_tie_that_reads_a_level_edge_as_rising_is_caught_by_the_closed_mesh_property():
    """tests/mutants.py's tie_reads_level_edge_as_rising (b_y - a_y = 0 read as positive): the
    closed-mesh CI property (test_theorem_rays_from_inside_hit's check: rays_from_inside_hit and
    all_hits_parity) on the direction classes catches it (a ray through an edge in the origin's
    axis plane counted twice or not at all)."""
    mutant = "tie_reads_level_edge_as_rising"

    def check(case):
        T.rays_from_inside_hit(case)
        T.all_hits_parity(case)

    n = _caught(hs.closed_mesh_cases(max_rays=16, families=("directions",)), check, mutant,
                TIE_MUTANTS[mutant], 40)
    assert n is not None, f"{mutant} survived 40 examples of the direction classes"
