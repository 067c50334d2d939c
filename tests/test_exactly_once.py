"""Exactly once (issue 23): a ray through a shared edge or vertex is accepted by exactly one
triangle around it (the watertight test's tie rule, :func:`trail.intersect.edge_sign`), in each
of the test's three exact paths: float32 with the Dekker fallback, float32 with the x64
recomputation, float64.

The rule is checked against its definition (the sign at a moved point, in exact rational
arithmetic), then on enumerated configurations: fans around a vertex on the ray (every vertex
rotation, both facings, every dominant axis and sign of the direction), rays through every
vertex and edge midpoint of small closed meshes from inside and outside (silhouette vertices and
edges included: the count's parity is the winding number's), the conformance square of the
Vulkan CTS single-hit tests, and the same square through the traversals (all hits, F and R(k)).
The planted faults of the rule (tests/mutants.py, TIE_MUTANTS) are each caught.

Triangle tests run through one compiled brute force per path (RAYS x TRIANGLES,
padded); the traversals through the property harness's compiled programs.
"""

from __future__ import annotations

import contextlib
import fractions
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from properties import hard_case_strategies as hs
from properties import hard_cases as hc
from properties import harness
from trail import intersect

PATHS = ("float32", "float32-x64", "float64")
RAYS = 512  # rays per brute-force call (padded)
TRIANGLES = 512  # triangles per brute-force call (padded with never-hit degenerate ones): one
                 # shape, one compile per path


# ----------------------------------------------------------------------------- brute force

@functools.lru_cache(maxsize=None)
def _compiled(path: str, variant: str):
    """Which of tri [K, 3, 3] each ray hits: bool [R, K]; compiled once per path, shape and
    ``variant`` (a planted fault gets a fresh trace)."""
    dt = jnp.float64 if path == "float64" else jnp.float32

    def one(o, d, tri):
        ray = intersect.make_ray(o, d, dt(0), dt(jnp.inf))
        return jnp.isfinite(intersect.triangles(ray, tri, "watertight")[0])

    return jax.jit(jax.vmap(one, in_axes=(0, 0, None)))


def hits(o, d, tri, *, path: str, variant: str = ""):
    """bool [R, K]: ray i (origins, directions float64 [R, 3] holding float32 values) hits
    triangle k of tri [K, 3, 3] (float32 values, K <= TRIANGLES) over [0, inf), in ``path``.
    Rays are padded to a multiple of RAYS, triangles to TRIANGLES with a degenerate one."""
    o, d, tri = (np.asarray(x, np.float64) for x in (o, d, tri))
    r, k = len(o), len(tri)
    assert k <= TRIANGLES
    tri = np.concatenate([tri, np.zeros((TRIANGLES - k, 3, 3))])
    pad = -r % RAYS
    o = np.concatenate([o, np.zeros((pad, 3))])
    d = np.concatenate([d, np.tile([0.0, 0.0, 1.0], (pad, 1))])
    np_dt = np.float64 if path == "float64" else np.float32
    assert np.array_equal(o.astype(np.float32), o) and np.array_equal(tri.astype(np.float32), tri)
    fn = _compiled(path, variant)
    with (jax.enable_x64() if path != "float32" else contextlib.nullcontext()):
        out = [np.asarray(fn(jnp.asarray(o[s:s + RAYS], np_dt), jnp.asarray(d[s:s + RAYS], np_dt),
                             jnp.asarray(tri, np_dt))) for s in range(0, len(o), RAYS)]
    return np.concatenate(out)[:r, :k]


# ----------------------------------------------------------------------------- the rule itself

def _limit_sign(ax, ay, bx, by):
    """The sign of E(p) = (a - p) x (b - p) at p = (eps, eps^2) as eps -> 0+, in exact rational
    arithmetic: E(p) is a polynomial c0 + c1 eps + c2 eps^2 (+ 0 eps^3, the p x p term), whose
    sign for small eps is that of its first non-zero coefficient."""
    ax, ay, bx, by = (fractions.Fraction(float(c)) for c in (ax, ay, bx, by))
    for c in (ax * by - ay * bx, -(by - ay), bx - ax):
        if c:
            return 1 if c > 0 else -1
    return 0


_COORDS = (-2.0, -1.0, -0.5, -0.0, 0.0, 0.5, 1.0, 2.0, 3.0, 2.0 ** -60)  # products exact in float32


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_edge_sign_is_the_sign_at_the_moved_point_and_flips_with_the_edge(dtype):
    """Every pair of end points from a small set (signed zeros, equal coordinates, a tiny one):
    edge_sign(E, a, b) is sign(E) where E != 0, else the limit sign at the moved point
    (:func:`_limit_sign`, exact), 0 only for a == b; and edge_sign(-E, b, a) = -edge_sign(E, a, b)."""
    q = np.array(list(itertools.product(_COORDS, repeat=4)), np.float64).T  # ax, ay, bx, by
    want = np.array([_limit_sign(*c) for c in q.T])
    with (jax.enable_x64() if dtype == np.float64 else contextlib.nullcontext()):
        x = [jnp.asarray(c, dtype) for c in q]
        E = x[0] * x[3] - x[1] * x[2]  # exact products: the sign is exact
        got = np.asarray(intersect.edge_sign(E, *x))
        back = np.asarray(intersect.edge_sign(-E, x[2], x[3], x[0], x[1]))
    assert got.dtype == np.int8
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(back, -got)
    assert np.array_equal(got == 0, (q[0] == q[2]) & (q[1] == q[3]))


# ----------------------------------------------------------------------------- fans

# rims (offsets from the centre in the plane across the ray, counter-clockwise) whose spokes
# include the axis directions (an edge with dy = 0 or dx = 0 through the pierce point)
RIMS = {
    "square": [(4, 0), (0, 4), (-4, 0), (0, -4)],
    "triangle": [(4, 0), (-2, 4), (-2, -4)],
    "hexagon": [(4, 0), (2, 4), (-2, 4), (-4, 0), (-2, -4), (2, -4)],
    "octagon": [(4, 0), (4, 4), (0, 4), (-4, 4), (-4, 0), (-4, -4), (0, -4), (4, -4)],
    "skewed": [(3, 1), (-1, 5), (-6, -1), (2, -3)],
    "no-axis-spoke": [(3, 1), (1, 3), (-2, 1), (-1, -3), (2, -2)],
    "obtuse": [(8, 0), (-1, 1), (-1, -1)],
}
# directions: every dominant axis and sign, along the axis (an exact shear) and tilted by
# powers of two (still exact), so the sheared coordinates of the centre are exactly 0
DIRECTIONS = [(0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0),
              (0.25, 0.5, 1), (-0.5, 0.25, -1), (1, -0.25, 0.125), (0.5, -1, 0.25),
              # a zero component on each axis, +0 and -0 (issue 28): the shear leaves that sheared
              # coordinate exact, so every spoke in the ray's axis plane lies on a sheared axis
              (-0.0, 0.5, 1), (0.0, -0.25, -1), (0.5, -0.0, -1), (-1, 0.0, 0.25), (1, 0.25, -0.0),
              (0.5, -1, 0.0), (-0.0, -0.0, 1), (0.0, -1, -0.0), (-1, -0.0, 0.0)]


def fans_through_their_centre():
    """(name, triangles [m, 3, 3], origins [n, 3], directions [n, 3]): each fan of RIMS around
    the centre (8, 8, 8) with its rim at heights -1, 0, 1 along the dominant axis, a ray in each
    direction of DIRECTIONS through the centre, and rays through the midpoint of every spoke."""
    c = np.full(3, 8.0)
    out = []
    for (name, rim), d in itertools.product(RIMS.items(), DIRECTIONS):
        d = np.asarray(d, np.float64)
        e1, e2, k = hc.axis_frame(d)
        h = np.zeros(3)
        h[k] = 1.0
        rim3 = np.array([c + a * e1 + b * e2 + ((i % 3) - 1) * h for i, (a, b) in enumerate(rim)])
        targets = np.concatenate([c[None], (c + rim3) / 2])
        o = targets - 16 * d
        out.append((f"{name}/{tuple(d)}", hc.fan(c, rim3), o, np.broadcast_to(16 * d, o.shape)))
    return out


def claims(tri, o, d, path, variant=""):
    """[n] number of the fan's triangles that each ray hits, checking first that every triangle
    decides the same for each of its 3 vertex rotations and both facings (the rule depends on
    the vertex set only): int [n]."""
    versions = [np.roll(t, r, axis=1) for t in (tri, tri[:, ::-1]) for r in range(3)]
    got = hits(o, d, np.concatenate(versions), path=path, variant=variant).reshape(len(o), 6, len(tri))
    same = (got == got[:, :1]).all(axis=1)
    assert same.all(), (f"a triangle's decision changes with its vertex rotation or facing: ray "
                        f"{np.argwhere(~same)[0][0]}, triangle {np.argwhere(~same)[0][1]}")
    return got[:, 0].sum(axis=1)


def check_fans(path, variant=""):
    n = 0
    for name, tri, o, d in fans_through_their_centre():
        assert hc.fan_covers(tri, d[0]), name
        c = claims(tri, o, d, path, variant)
        assert (c == 1).all(), (f"fan {name}: rays through the centre and the spoke midpoints "
                                f"claimed {c.tolist()} times, not once each")
        n += len(o)
    return n


@pytest.mark.parametrize("path", PATHS)
def test_every_fan_claims_a_ray_through_its_vertex_exactly_once(path):
    """133 fans (7 rims x 19 directions: every dominant axis and sign, zero components on each
    axis, +0 and -0) around a vertex exactly on the ray, the rim at three heights: the ray through the centre and those through every spoke's midpoint are claimed by
    exactly one triangle, whatever the vertex rotation and facing of each triangle."""
    assert check_fans(path) == sum(len(r) + 1 for r in RIMS.values()) * len(DIRECTIONS)


# tiny and subnormal components (issue 28): the origin, 16 d before the target, rounds to float32,
# so the ray passes within ~1e-29 of the centre; the sheared coordinates of the centre are that
# small, and their products with the rim's reach the bottom of float32's normal range
TINY = (1e-30, -1e-30, 1e-20, -1e-12, 2.0 ** -140, -(2.0 ** -130))


def tiny_component_directions():
    """Directions of DIRECTIONS's tilted kind with one non-dominant component replaced by each of
    TINY, on every axis (float32 values)."""
    out = []
    for base, t in itertools.product(((0.25, 0.5, 1), (-0.5, 0.25, -1), (1, -0.25, 0.125), (0.5, -1, 0.25)), TINY):
        k = int(np.argmax(np.abs(base)))
        for a in range(3):
            if a != k:
                d = list(base)
                d[a] = t
                out.append(tuple(float(np.float32(c)) for c in d))
    return out


def test_fans_claim_rays_with_tiny_and_subnormal_direction_components_exactly_once():
    """The fans of RIMS along directions with a tiny (1e-30 ... 1e-12) or float32-subnormal
    component (48 directions), origins rounded to float32: the ray through (nearly) the centre
    and those through the spoke midpoints are claimed by exactly one triangle, in the float32
    path (the exact fallback's range: docs/watertightness.md)."""
    n = 0
    for name, rim in RIMS.items():
        for d in tiny_component_directions():
            d = np.asarray(d, np.float64)
            e1, e2, k = hc.axis_frame(d)
            c, h = np.full(3, 8.0), np.zeros(3)
            h[k] = 1.0
            rim3 = np.array([c + a * e1 + b * e2 + ((i % 3) - 1) * h for i, (a, b) in enumerate(rim)])
            targets = np.concatenate([c[None], (c + rim3) / 2])
            o = hc.as_dtype(targets - 16 * d)
            got = claims(hc.fan(c, rim3), o, np.broadcast_to(16 * d, o.shape), "float32")
            assert (got == 1).all(), f"fan {name} along {d.tolist()}: claimed {got.tolist()}"
            n += len(o)
    assert n == sum(len(r) + 1 for r in RIMS.values()) * 48


@settings(max_examples=30, deadline=None)
@given(hs.vertex_fans())
def test_property_a_fan_claims_a_ray_through_its_vertex_once(fan):
    """Random fans around a float32 vertex, seen along random float32 directions aimed at the
    vertex (exactly where float32 allows) and at the spokes' midpoints: the shear rounds, so the
    ray meets the vertex's sheared point nearly, and exactly one triangle claims it in every
    path, whatever the vertex rotation and facing."""
    tri, o, d = fan
    for path in PATHS:
        assert (claims(tri, o, d, path) == 1).all(), path


# ----------------------------------------------------------------------------- closed meshes

def _octahedron():
    v = np.array([[2, 0, 0], [-2, 0, 0], [0, 2, 0], [0, -2, 0], [0, 0, 2], [0, 0, -2]], np.float64)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, f


def _cube():
    v = np.array(list(itertools.product((0.0, 2.0), repeat=3)))
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, e in quads for t in ((a, b, c), (a, c, e))])
    return v, f


def _notched():
    """A non-convex closed mesh: three cubes of the CAD lattice in an L (a reentrant edge and
    vertices where faces fold inward)."""
    m = hc.cad_mesh(2, cells=(2, 2, 1), tjunctions=0, overlaps=0, duplicates=0, zero_area=0)
    assert len(m.faces) == 28  # 3 cubes
    return m.vertices / 4 - 1, m.faces


MESHES = {"octahedron": _octahedron, "cube": _cube, "notched": _notched}
# origins: points of a lattice in the bounding box (those inside, exact dyadics) and outside on
# axes, diagonals and skew points (rays from outside through vertices and edges there are often
# silhouettes: they touch, and count 0)
LATTICE = (0.3125, 0.4375, 0.6875)
OUTSIDE = [(6, 0, 0), (0, -6, 0), (0, 0, 6), (6, 6, 0), (-6, 6, 6), (6, 1, -2), (3, 7, 1)]


def mesh_rays(name):
    """(triangles [F, 3, 3], origins [n, 3], directions [n, 3], winding numbers [n]): rays from
    up to four lattice points inside the mesh and every point of OUTSIDE through every vertex
    and every edge midpoint of the mesh, the aim exact (all coordinates small dyadics)."""
    v, f = MESHES[name]()
    lo, hi = v.min(0), v.max(0)
    e, _ = hc.edges(f)
    targets = np.concatenate([v, (v[e[:, 0]] + v[e[:, 1]]) / 2])
    grid = lo + np.array(list(itertools.product(LATTICE, repeat=3))) * (hi - lo)
    grid = grid[(hc.winding_numbers(v, f, grid) > 0.5) & (hc.surface_distance(v, f, grid) > 0.1)]
    starts = np.concatenate([grid[:4], np.array(OUTSIDE, np.float64)])
    o = np.repeat(starts, len(targets), axis=0)
    t = np.tile(targets, (len(starts), 1))
    w = np.repeat(hc.winding_numbers(v, f, starts), len(targets))
    return v[f], o, t - o, w


def check_meshes(path, variant=""):
    silhouettes = 0
    for name in MESHES:
        tri, o, d, w = mesh_rays(name)
        assert np.allclose(w, np.round(w), atol=1e-9) and set(np.round(w)) == {0.0, 1.0}
        n = claims(tri, o, d, path, variant)
        bad = np.flatnonzero(n % 2 != np.round(w) % 2)
        assert not bad.size, (f"{name}: ray {bad[0]} from {o[bad[0]]} through {o[bad[0]] + d[bad[0]]}"
                              f" counts {n[bad[0]]} hits, winding number {w[bad[0]]:.0f} "
                              f"({bad.size} of {len(n)} rays of the wrong parity)")
        inside = np.round(w) == 1
        if name != "notched":  # convex: exactly one crossing from inside
            assert (n[inside] == 1).all(), name
        silhouettes += int(((n == 0) & ~inside).sum())
    return silhouettes


def shared_rays(name):
    """Like :func:`mesh_rays`, but every origin shares one coordinate with the vertex or edge
    midpoint it is aimed at (issue 28): a lattice point inside with that coordinate replaced,
    kept where it is still inside and at least 0.1 from the surface; so the direction has a zero
    component, +0 and, for a second copy of each ray, -0. (triangles, origins, directions,
    winding numbers)"""
    v, f = MESHES[name]()
    lo, hi = v.min(0), v.max(0)
    e, _ = hc.edges(f)
    targets = np.concatenate([v, (v[e[:, 0]] + v[e[:, 1]]) / 2])
    grid = lo + np.array(list(itertools.product(LATTICE, repeat=3))) * (hi - lo)
    o = np.repeat(grid, len(targets) * 3, axis=0)
    t = np.tile(np.repeat(targets, 3, axis=0), (len(grid), 1))
    k = np.tile(np.arange(3), len(grid) * len(targets))
    rows = np.arange(len(o))
    o[rows, k] = t[rows, k]
    keep = (np.abs(hc.winding_numbers(v, f, o) - 1) < 1e-9) & (hc.surface_distance(v, f, o) > 0.1)
    o, t, k = o[keep], t[keep], k[keep]
    d = t - o
    neg = d.copy()
    neg[np.arange(len(d)), k] = -0.0
    return v[f], np.concatenate([o, o]), np.concatenate([d, neg]), np.ones(2 * len(o))


def check_shared(path, variant=""):
    n = 0
    for name in MESHES:
        tri, o, d, w = shared_rays(name)
        c = claims(tri, o, d, path, variant)
        bad = np.flatnonzero(c % 2 != 1)
        assert not bad.size, (f"{name}: ray {bad[0]} from {o[bad[0]]} along {d[bad[0]].tolist()} "
                              f"(a zero component) counts {c[bad[0]]} hits from inside "
                              f"({bad.size} of {len(c)} rays of the wrong parity)")
        if name != "notched":
            assert (c == 1).all(), name
        n += len(c)
    return n


@pytest.mark.parametrize("path", PATHS)
def test_rays_from_origins_sharing_the_targets_coordinate_count_crossings_right(path):
    """Every vertex and edge midpoint of the three closed meshes, from inside points that share
    one of its coordinates (the direction has an exactly zero component there, +0 and -0; the
    issue-28 class): an odd number of hits, exactly 1 in the convex meshes."""
    assert check_shared(path) > 200


@pytest.mark.parametrize("path", PATHS)
def test_rays_through_every_vertex_and_edge_of_closed_meshes_count_crossings_right(path):
    """Every vertex and edge midpoint of an octahedron, a cube and a notched box, from inside
    and outside: the number of triangles hit has the parity of the winding number (odd from
    inside, even from outside, silhouettes included), exactly 1 from inside a convex mesh, and
    for every triangle the same for each vertex rotation and facing (meshes of at most 16
    triangles)."""
    assert check_meshes(path) > 20  # silhouette rays (from outside, touching, counted 0) occur


# ----------------------------------------------------------------------------- the conformance square

@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("cells,flat", [(2, False), (3, False), (8, False), (16, False), (8, True)])
def test_conformance_square_every_ray_hits_exactly_once(cells, flat, path):
    """The Vulkan CTS single-hit scene (unit square, cells x cells cells of two triangles,
    vertices at random depths, or all coplanar) with 64 x 64 rays along +z through pixel
    centres, every interior grid vertex and edge midpoint: each ray hits exactly one triangle.
    For cells dividing 64, many pixel centres lie exactly on a diagonal (the tie; for 3 cells,
    whose grid coordinates are rounded, a few)."""
    sq = hc.conformance_square(cells, 64, seed=cells, flat=flat)
    n = hits(sq.origins, sq.directions, sq.vertices[sq.faces], path=path).sum(axis=1)
    bad = np.flatnonzero(n != 1)
    assert not bad.size, (f"{bad.size} of {len(n)} rays hit {sorted(set(n[bad].tolist()))} triangles; "
                          f"first: {hc.SQUARE_RAYS[sq.kind[bad[0]]]} ray at {sq.origins[bad[0]]}")
    if 64 % cells == 0:  # every cell's diagonal runs through 64 / cells pixel centres
        assert sq.on_diagonal.sum() == 64 * cells


def test_conformance_square_through_the_traversals_all_hits_once():
    """A square of 4 x 4 cells (32 triangles: the harness's small size class, whose programs the
    property tests compile too) with 16 x 16 pixels through F and R(k) (all hits over [0, inf),
    widths 2 and 8, in batches of 16 rays): n_hits is 1 for every ray, and the closest hit is the
    triangle the brute force names."""
    import trail

    sq = hc.conformance_square(4, 16, seed=1)
    want = np.argmax(hits(sq.origins, sq.directions, sq.vertices[sq.faces], path="float32"), axis=1)
    assert sq.on_diagonal.sum() == 64
    for width, k in ((2, 1), (8, 0)):
        bvh = trail.build(sq.vertices, sq.faces, width=width)
        padded = harness.bucket(bvh)
        assert harness._small(bvh)
        for algorithm in ("full", "restart"):
            for s in range(0, len(sq.origins), 16):
                r = harness.trace(bvh, sq.origins[s:s + 16], sq.directions[s:s + 16], algorithm=algorithm,
                                  k=k, width=width, query="all", padded=padded)
                where = (algorithm, width, s + np.flatnonzero(r.n_hits != 1)[:5])
                assert (r.n_hits == 1).all(), where
                np.testing.assert_array_equal(r.prim, want[s:s + 16], err_msg=str(where))


# ----------------------------------------------------------------------------- planted faults

from mutants import TIE_MUTANTS  # noqa: E402


@pytest.mark.parametrize("mutant", sorted(TIE_MUTANTS))
def test_tie_mutant_is_caught(mutant):
    """Each planted fault of the tie rule fails the fan or the closed-mesh checks above (which
    the real rule passes, see the tests above), in the float32 path."""
    caught = []
    with TIE_MUTANTS[mutant]():
        for check in (check_fans, check_meshes, check_shared):
            try:
                check("float32", variant=mutant)
            except AssertionError as e:
                caught.append(f"{check.__name__}: {str(e).splitlines()[0]}")
    assert caught, f"mutant {mutant} passed every exactly-once check"


# ----------------------------------------------------------------------------- the documented limits

def test_documented_limits():
    """docs/watertightness.md, "Where exactly once cannot hold": the examples as the page states
    them, in every exact path (the origin on the surface too, issue 28)."""
    a, b, e, d = (np.array(p) for p in ((0.0, 0, 0), (4.0, 2, 1), (3.0, -2, 0), (1.0, 4, 1)))
    m = (a + b) / 2
    tj = np.array([[a, b, e], [b, m, d], [m, a, d], [b, a, m]])  # N, H1, H2, sliver
    o = np.array([[2, 1, 8.5], [-7.734375, 5.015625, 14.609375]])
    dirs = np.array([[0, 0, -8.0], [9.734375, -4.015625, -14.109375]])
    assert (o + dirs == m).all()
    rng = np.random.default_rng(0)  # rays through m from random origins, aimed exactly
    ro = np.round(rng.uniform(-8, 8, (4096, 3)) * 64) / 64 + [0, 0, 8.0]
    rd = (m - ro).astype(np.float32).astype(np.float64)
    assert np.all(ro + rd == m)

    top = (0, 0, 2.0)  # the shared edge: a-top
    tets = np.array([t for c1, c2 in (((2.0, 1, 1), (2.0, -1, 1)), ((-2.0, -1, 1), (-2.0, 1, 1)))
                     for t in ((a, c1, c2), (a, c2, top), (a, top, c1), (top, c2, c1))])
    v, f = _cube()
    for path in PATHS:
        np.testing.assert_array_equal(hits(o, dirs, tj, path=path), [[0, 1, 0, 0], [1, 1, 0, 1]])
        n = hits(ro, rd, tj, path=path).sum(axis=1)
        assert np.bincount(n, minlength=4)[3] == (1132 if path == "float64" else 1198), path
        assert set(n) == {1, 3}, path
        two = hits(np.array([[1, 0, 1.0], [0, -5, 1.0]]), np.array([[-1, 0, 0.0], [0, 5, 0.0]]), tets,
                   path=path)
        assert two.sum(axis=1).tolist() == [3, 2], path
        assert two[0, :4].sum() == 1 and two[0, 4:].sum() == 2 and two[1, :4].sum() == 2
        along = hits(np.array([[-1, 0, 0.0]]), np.array([[1, 0, 0.0]]), v[f], path=path)[0]
        x0 = np.all(v[f][:, :, 0] == 0, axis=1)
        x2 = np.all(v[f][:, :, 0] == 2, axis=1)
        assert along.sum() == 2 and along[x0].sum() == 1 and along[x2].sum() == 1, path
        # an origin on the surface, the ray in its face's plane (issue 28): from the top face
        # y = 2 the moved ray passes outside (0 hits), from the bottom face y = 0 inside (the
        # face x = 0 once); -0 in place of +0 changes nothing
        on = hits(np.array([[1, 2, 1.0], [1, 0, 1.0], [1, 2, 1.0], [1, 0, 1.0]]),
                  np.array([[-1, 0, 0.0], [-1, 0, 0.0], [-1, -0.0, 0.0], [-1, -0.0, -0.0]]), v[f], path=path)
        assert on.sum(axis=1).tolist() == [0, 1, 0, 1] and on[1, x0].sum() == 1, path


def test_issue_28_example_starts_on_the_surface():
    """The deep hunt's example miss (box.STL translated by (1, 0.37, -0.61) 1e4 |extents|): its
    float32 origin lies on the top face (distance 0; its generalised winding number reads 1, a
    coplanar triangle's solid angle being atan2(+-0, negative)), and the ray runs in that face's
    plane: the documented limit above, not a ray from inside. The brute force misses it."""
    import trail
    from trail.scene import shared_scenes

    box = [p for p in shared_scenes() if p.name == "box.STL"]
    if not box:
        pytest.skip("the shared scenes are not beside the checkout")
    from trail import scene

    v, f = scene.load(box[0])
    v = hc.as_dtype(v + np.array([1, 0.37, -0.61]) * 1e4 * np.linalg.norm(np.ptp(v, axis=0)))
    o = np.array([[93212.16, 34492.855, -56849.03]], np.float32)
    d = np.array([[-0.9709259, 0, 0.23938015]], np.float32)
    assert o[0, 1] == v[:, 1].max() and d[0, 1] == 0
    assert hc.surface_distance(v, f, o.astype(np.float64))[0] == 0
    bvh = trail.build(v, f, width=6)
    assert int(trail.closest_hit_brute_force(bvh, o, d).prim[0]) == -1
