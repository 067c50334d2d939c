"""Numerical stability on hard cases (issue 5): the watertight test's exact edge fallback, rays
from inside closed meshes, rays at shared edges and vertices, box faces, zero direction
components, a 1e5 offset, invalid rays, degenerate triangles, and F = R(k) bit for bit on all of
them.

Every scene is a float32-rounded embedded mesh (trail/data only). All scenes of one width share
one padded layout and every traversal call takes exactly N_RAYS rays, so each (width, traversal)
pair compiles once for the whole file: 8 compiles (widths 2, 8 x F, R(0), R(1), R(5)).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

import trail
from properties import hard_case_strategies as hs
from properties import hard_cases as hc
from trail import intersect, scene
from trail.bvh import next_bucket, pad

N_RAYS = 1024
KS = (0, 1, 5)
MESHES = ("torus", "box", "fandisk")
PLACEMENTS = ("identity", "offset-1e5")
SCENES = [(m, p) for m in MESHES for p in PLACEMENTS]
SWEEP = SCENES + [("featuretype", "identity")]  # + CAD with many axis-aligned faces
POOL = 96  # interior origins per scene


# ----------------------------------------------------------------------------- scenes and rays


@functools.lru_cache(maxsize=None)
def geometry(name, placement):
    """Float32-rounded vertices (as float64) and faces of a mesh in a placement."""
    v, f = scene.load(name)
    return hc.as_dtype(hc.transform(v, **hc.TRANSFORMS[placement])), f


@functools.lru_cache(maxsize=None)
def degenerate_geometry():
    v, f = geometry("torus", "identity")
    return hc.degenerate_scene(v, f, 300, seed=11)


def _all_geometry():
    out = {key: geometry(*key) for key in SWEEP}
    v, f, _ = degenerate_geometry()
    out["degenerate"] = (v, f)
    return out


@functools.lru_cache(maxsize=None)
def layout(width):
    """Every scene's BVH at this width, padded to one layout (node and triangle rows, static
    depth and max_leaf: larger values only add empty rows, unused trail levels and masked leaf
    slots), so that one compiled traversal serves them all."""
    built = {key: trail.build(v, f, width=width) for key, (v, f) in _all_geometry().items()}
    nodes = next_bucket(max(b.num_nodes for b in built.values()))
    tris = next_bucket(max(b.num_triangles for b in built.values()))
    depth = max(b.depth for b in built.values())
    max_leaf = max(b.max_leaf for b in built.values())
    return {key: dataclasses.replace(pad(b, nodes=nodes, triangles=tris), depth=depth,
                                     max_leaf=max_leaf)
            for key, b in built.items()}


def bvh_of(key, width):
    return layout(width)[key]


def _fit(r: hc.Rays, seed) -> hc.Rays:
    """Exactly N_RAYS rays: cut, or padded with copies drawn from r."""
    if len(r) >= N_RAYS:
        return r.take(slice(0, N_RAYS))
    rng = np.random.default_rng(seed)
    return hc.concat(r, r.take(rng.integers(len(r), size=N_RAYS - len(r))))


@functools.lru_cache(maxsize=None)
def origins(key):
    v, f = geometry(*key)
    return hc.interior_points(v, f, POOL, seed=5)


@functools.lru_cache(maxsize=None)
def inside(key):
    """N_RAYS rays from inside: a third random, a third at vertices, a third at edge midpoints."""
    v, f = geometry(*key)
    return hc.inside_rays(v, f, N_RAYS, seed=6, origins=origins(key))


@functools.lru_cache(maxsize=None)
def mixed(key):
    """N_RAYS hard rays of every other family: axis-parallel, at axis-aligned faces (points,
    vertices, edges, grazing, in-plane), starting on the surface, and invalid."""
    v, f = geometry(*key)
    n = N_RAYS // 4
    r = hc.concat(hc.axis_rays(v, n, seed=7), hc.face_rays(v, f, n, seed=8),
                  hc.surface_origin_rays(v, f, n, seed=9), hc.invalid_rays(v, n // 2, seed=10),
                  hc.inside_rays(v, f, n // 2, seed=12, origins=origins(key)))
    return _fit(r, 13)


def trace(kind, key, width, r: hc.Rays, **kw):
    bvh = bvh_of(key, width)
    args = (bvh, r.origins, r.directions)
    bounds = dict(tmin=r.tmin.astype(np.float32), tmax=r.tmax.astype(np.float32))
    if kind == "F":
        return trail.closest_hit_full_stack(*args, **bounds, **kw)
    return trail.closest_hit(*args, stack_size=int(kind[1:]), **bounds, **kw)


def bits(h):
    """(t, prim, u, v) with floats as raw bits, so -0.0 != +0.0 and NaN == NaN of the same bits."""
    return (np.asarray(h.t).view(np.uint32), np.asarray(h.prim), np.asarray(h.u).view(np.uint32),
            np.asarray(h.v).view(np.uint32))


def describe(r: hc.Rays, i):
    o, d = r.origins[i], r.directions[i]
    return (f"ray {i} ({hc.KINDS[r.kind[i]]}): origin {[float(x).hex() for x in o]}, direction "
            f"{[float(x).hex() for x in d]}, tmin {r.tmin[i]!r}, tmax {r.tmax[i]!r}")


# ----------------------------------------------------------------------------- exact edge function

def _sign64(ax, ay, bx, by):
    """sign(ax * by - ay * bx) for float32 inputs: the products are exact in float64 and one
    rounding of their difference keeps its sign."""
    a, b, c, d = (np.asarray(x, np.float32).astype(np.float64) for x in (ax, ay, bx, by))
    return np.sign(a * d - b * c)


_edge32 = jax.jit(lambda a, b, c, d: intersect.edge_exact(a, b, c, d, jnp.zeros((), jnp.uint32)))


def _adversarial_quadruples(n, seed, spread=30, scale=1.0):
    """(ax, ay, bx, by) float32 [n] whose products ax*by and ay*bx round to the same float32 much
    of the time (so the main path's edge function is exactly 0) although they differ exactly:
    by = fl(ay * bx / ax) nudged by an ulp, the x pair and the y pair each scaled by 2^k,
    |k| <= spread, times ``scale``. With spread 30 the products stay >= 2^-60, inside the
    fallback's exact range (products >= 2^-75; outside it answers 0, checked separately)."""
    rng = np.random.default_rng(seed)
    ax, ay, bx = (rng.uniform(1, 2, n) * np.where(rng.random(n) < 0.5, -1, 1) for _ in range(3))
    ax, ay, bx = (np.float32(x) for x in (ax, ay, bx))
    by = (ay.astype(np.float64) * bx / ax).astype(np.float32)
    by = np.nextafter(by, np.where(rng.random(n) < 0.5, np.float32(np.inf), np.float32(-np.inf)))
    by = np.where(rng.random(n) < 0.3, (ay.astype(np.float64) * bx / ax).astype(np.float32), by)
    sx, sy = (np.exp2(rng.integers(-spread, spread + 1, n)) * scale for _ in range(2))
    return tuple(np.asarray(x * s_, np.float64).astype(np.float32)
                 for x, s_ in ((ax, sx), (ay, sy), (bx, sx), (by, sy)))


EDGE_CASES = {
    "random": lambda n, rng: tuple(rng.standard_normal((4, n)).astype(np.float32)),
    "rounded-equal-products": lambda n, rng: _adversarial_quadruples(n, int(rng.integers(1 << 30))),
    "small-integers": lambda n, rng: tuple(rng.integers(-6, 7, (4, n)).astype(np.float32)),
    "exponents-pm-30": lambda n, rng: tuple(
        (rng.uniform(1, 2, (4, n)) * np.exp2(rng.integers(-30, 31, (4, n)))
         * np.where(rng.random((4, n)) < 0.5, -1, 1)).astype(np.float32)),
    "with-zeros": lambda n, rng: tuple(np.where(rng.random((4, n)) < 0.3, 0.0,
                                                rng.standard_normal((4, n))).astype(np.float32)),
    "tiny-scene-1e-6": lambda n, rng: _adversarial_quadruples(n, int(rng.integers(1 << 30)), 10, 1e-6),
    "huge-scene-1e9": lambda n, rng: _adversarial_quadruples(n, int(rng.integers(1 << 30)), 10, 1e9),
    # products of 1e-40 (float32 subnormals, flushed on XLA CPU): below the Dekker fallback's own
    # range, decided by the power-of-two rescaling of each pair (issue 28: sheared coordinates
    # made tiny by a tiny direction component)
    "tiny-coordinates-1e-20": lambda n, rng: _adversarial_quadruples(n, int(rng.integers(1 << 30)), 10, 1e-20),
    "one-pair-tiny": lambda n, rng: tuple(x * np.float32(s_) for x, s_ in zip(
        _adversarial_quadruples(n, int(rng.integers(1 << 30)), 4), (1.0, 1e-33, 1.0, 1e-33))),
}


@pytest.mark.parametrize("case", list(EDGE_CASES))
def test_exact_edge_function_has_the_float64_sign(case):
    rng = np.random.default_rng(sorted(EDGE_CASES).index(case))
    ax, ay, bx, by = EDGE_CASES[case](200_000, rng)
    got = np.sign(np.asarray(_edge32(ax, ay, bx, by)).astype(np.float64))
    want = _sign64(ax, ay, bx, by)
    wrong = np.flatnonzero(got != want)
    assert wrong.size == 0, (f"{wrong.size} wrong signs, first: ax, ay, bx, by = "
                             f"{[float(x[wrong[0]]).hex() for x in (ax, ay, bx, by)]}: "
                             f"{got[wrong[0]]} instead of {want[wrong[0]]}")
    if case == "rounded-equal-products":   # the inputs do hit the fallback's case
        main = np.asarray(ax * by, np.float32) - np.asarray(ay * bx, np.float32)
        assert np.mean((main == 0) & (want != 0)) > 0.3


@pytest.mark.parametrize("spread", [45, 60, 100])
def test_exact_edge_function_is_never_of_the_wrong_sign_beyond_its_range(spread):
    """Coordinates spread over 90 to 200 binades: exactness is not guaranteed there (products below
    2^-75, subnormal determinants, splits that overflow); the sign is the exact one or 0."""
    rng = np.random.default_rng(spread)
    n = 200_000
    x = (rng.uniform(1, 2, (4, n)) * np.exp2(rng.integers(-spread, spread + 1, (4, n)))
         * np.where(rng.random((4, n)) < 0.5, -1, 1)).astype(np.float32)
    for q in (tuple(x), _adversarial_quadruples(n, spread + 1, spread)):
        got = np.sign(np.asarray(_edge32(*q)).astype(np.float64))
        want = _sign64(*q)
        assert np.all((got == want) | (got == 0))


@settings(max_examples=300)
@given(hs.edge_quadruples())
def test_property_exact_edge_function_has_the_float64_sign(q):
    got = np.sign(float(_edge32(*(np.asarray(x, np.float32) for x in q))))
    assert got == _sign64(*q)


def test_two_product_is_error_free():
    rng = np.random.default_rng(4)
    a, b = (rng.uniform(-2, 2, 100_000).astype(np.float32) for _ in range(2))
    p, e = jax.jit(lambda a, b: intersect.two_product(a, b, jnp.zeros((), jnp.uint32)))(a, b)
    p, e = np.asarray(p), np.asarray(e)
    np.testing.assert_array_equal(p, a * b)
    exact = a.astype(np.float64) * b.astype(np.float64)
    np.testing.assert_array_equal(p.astype(np.float64) + e.astype(np.float64), exact)


# The ray is an argument, not a constant: with a constant ray, Ray.zero is a compile-time 0 and
# XLA folds the rounding barriers away (then FMA contraction breaks Dekker's products).
_triangles_of_one_ray = jax.jit(jax.vmap(lambda o, d, tri: intersect.triangles(
    intersect.make_ray(o, d, jnp.float32(0), jnp.float32(jnp.inf)), tri, "watertight")[0],
    in_axes=(None, None, 0)))


def test_fallback_decides_an_edge_the_main_path_reads_as_zero():
    """A ray along +z from the origin (the shear is then exact: the sheared vertices are the
    triangle's x, y) and two triangles sharing an edge B-C with fl(Cx By) == fl(Cy Bx) but
    Cx By != Cy Bx: the main path reads the shared edge function as 0 (both triangles would be
    hit). With the exact sign exactly one of them is hit, the one float64 says."""
    ax, ay, bx, by = _adversarial_quadruples(20_000, 6)
    c = np.stack([ax, ay], axis=1).astype(np.float64)
    b = np.stack([bx, by], axis=1).astype(np.float64)
    rounded_zero = (ax * by) == (ay * bx)
    exact = _sign64(ax, ay, bx, by)
    keep = rounded_zero & (exact != 0)
    c, b = c[keep], b[keep]
    mid = (b + c) / 2
    normal = np.stack([-(c - b)[:, 1], (c - b)[:, 0]], axis=1)
    tris = []
    for a, (p, q) in (((mid + 4 * normal), (b, c)), ((mid - 4 * normal), (c, b))):
        xy = np.stack([a, p, q], axis=1).astype(np.float32)  # [n, 3 vertices, 2]
        tris.append(np.concatenate([xy, np.ones(xy.shape[:2] + (1,), np.float32)], axis=2))
    tri = np.stack(tris, axis=1)  # [n, 2 triangles, 3, 3]

    def inside64(t_):
        x, y = t_[..., 0].astype(np.float64), t_[..., 1].astype(np.float64)
        e = np.stack([x[..., 2] * y[..., 1] - y[..., 2] * x[..., 1],
                      x[..., 0] * y[..., 2] - y[..., 0] * x[..., 2],
                      x[..., 1] * y[..., 0] - y[..., 1] * x[..., 0]], axis=-1)
        return np.all(e >= 0, axis=-1) | np.all(e <= 0, axis=-1)

    want = inside64(tri)  # [n, 2]
    one = want.sum(axis=1) == 1
    assert one.sum() >= 100, f"only {one.sum()} adversarial edge cases built"
    t = np.asarray(_triangles_of_one_ray(jnp.zeros(3, jnp.float32), jnp.array([0.0, 0, 1], jnp.float32),
                                         jnp.asarray(tri[one])))
    np.testing.assert_array_equal(np.isfinite(t), want[one])


X64_SCRIPT = textwrap.dedent("""
    import sys, numpy as np, jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    from trail import intersect
    z = np.load(sys.argv[1])
    f = jax.jit(jax.vmap(lambda o, d, tri: intersect.triangles(
        intersect.make_ray(o, d, jnp.float32(0), jnp.float32(jnp.inf)), tri, "watertight")[0]))
    t = f(jnp.asarray(z["o"], jnp.float32), jnp.asarray(z["d"], jnp.float32),
          jnp.asarray(z["tri"], jnp.float32))
    assert t.dtype == jnp.float32
    np.save(sys.argv[2], np.asarray(t))
""")


def test_x64_branch_and_float32_fallback_make_the_same_hit_decisions(tmp_path):
    """The float64 recomputation (x64 enabled, a separate process: x64 is process-wide) and the
    float32 Dekker fallback give every edge its exact sign, so they hit the same triangles."""
    v, f = geometry("box", "identity")
    r = inside(("box", "identity")).take(slice(0, 384))
    rng = np.random.default_rng(7)
    # each ray against the 4 triangles around its target (vertex rays) or random ones
    tri = v[f[rng.integers(len(f), size=(len(r), 4))]].astype(np.float32)
    vert = r.kind == hc.KIND["vertex"]
    for i in np.flatnonzero(vert):
        around = np.flatnonzero(np.any(f == r.target[i], axis=1))[:4]
        tri[i, :len(around)] = v[f[around]]
    np.savez(tmp_path / "in.npz", o=r.origins, d=r.directions, tri=tri)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    subprocess.run([sys.executable, "-c", X64_SCRIPT, str(tmp_path / "in.npz"), str(tmp_path / "t.npy")],
                   check=True, env=env, cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    t64 = np.load(tmp_path / "t.npy")
    t32 = np.asarray(jax.jit(jax.vmap(lambda o, d, tr: intersect.triangles(
        intersect.make_ray(o, d, jnp.float32(0), jnp.float32(jnp.inf)), tr, "watertight")[0]))(
        jnp.asarray(r.origins, jnp.float32), jnp.asarray(r.directions, jnp.float32), jnp.asarray(tri)))
    np.testing.assert_array_equal(np.isfinite(t32), np.isfinite(t64))
    # the vertex rays meet their vertex, most aimed exactly (edge functions exactly 0 there, the
    # tie rule's case): a third of them hit one of the 4 triangles tested (once, since issue 23)
    assert hc.exact_aim(r, v)[vert].mean() > 0.5
    assert np.isfinite(t32[vert]).any(axis=1).sum() > vert.sum() / 3


# ----------------------------------------------------------------------------- cull vs triangle

@pytest.mark.parametrize("intersector", intersect.INTERSECTORS)
def test_no_hit_is_before_the_entry_of_its_triangle_box(intersector):
    """The cull test is conservative w.r.t. the triangle test: for every hit, the entry distance
    box_entry computes for the triangle's own box (hence for every box around it, by
    monotonicity) is <= the hit's t, so a child holding the best hit is never culled by it.
    Before the clamp in intersect.triangles this failed on ~5% of these rays (box.STL: t up to
    1e-3 relative below the entry, 3000 times cull_bound's slack)."""
    key = ("box", "identity")
    v, f = geometry(*key)
    tri = jnp.asarray(v[f], jnp.float32)
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    r = hc.concat(inside(key).take(slice(0, 512)), mixed(key).take(slice(0, 512)))

    @jax.jit
    @jax.vmap
    def worst(o, d, t0, t1):
        ray = intersect.make_ray(o, d, t0, t1)
        t, _, _ = intersect.triangles(ray, tri, intersector)
        entry, _ = intersect.box_entry(ray, lo, hi, jnp.asarray(jnp.inf, jnp.float32))
        over = jnp.where(t < jnp.inf, entry - t, -jnp.inf)
        return jnp.max(over), jnp.sum(t < jnp.inf)

    over, hits = (np.asarray(x) for x in worst(*(jnp.asarray(a, jnp.float32)
                                                 for a in (r.origins, r.directions, r.tmin, r.tmax))))
    assert hits.sum() > 1000
    bad = np.flatnonzero(over > 0)
    assert bad.size == 0, f"{bad.size} rays hit a triangle before its box entry; {describe(r, bad[0])}"


# pinned: box.STL (float32), width 4. With the unclamped t these rays made R(0) enter a finished
# leaf again (leaf 2238, resp. 5836 and 5835) and skip one F visits (2300, resp. 5843 and 5845).
PINNED_LEAF_TWICE = [
    (["-0x1.376a94p-1", "0x1.63ccdep+2", "0x1.ed65bcp+2"], ["-0x1.063fbcp+2", "0x1.23ab10p+2", "0x1.c17064p+2"]),
    (["0x1.281fd8p+2", "0x1.954ac8p+2", "0x1.01f988p+3"], ["0x1.8c3270p+2", "0x1.d736ecp+1", "0x1.7aa030p+2"]),
]


INSTRUMENTED = dict(stats=True, record=64)  # one more compile each of F and R(0), shared below


def _pinned_rays():
    o = np.array([[float.fromhex(x) for x in ray[0]] for ray in PINNED_LEAF_TWICE])
    d = np.array([[float.fromhex(x) for x in ray[1]] for ray in PINNED_LEAF_TWICE])
    n = len(o)
    pinned = hc.Rays(o, d, np.zeros(n), np.full(n, np.inf), np.zeros(n, np.int8), np.full(n, -1))
    return _fit(hc.concat(pinned, mixed(("box", "identity"))), 2)


def test_pinned_box_face_hits_never_make_a_restart_enter_a_leaf_twice():
    key = ("box", "identity")
    r = _pinned_rays()
    full = trace("F", key, 4, r, **INSTRUMENTED)
    h = trace("R0", key, 4, r, **INSTRUMENTED)
    assert all(np.array_equal(x, y) for x, y in zip(bits(h), bits(full)))
    n_full, n_r = np.asarray(full.record.n), np.asarray(h.record.n)
    leaves_full, leaves_r = np.asarray(full.record.leaves), np.asarray(h.record.leaves)
    assert n_r[:2].min() >= 5, "the pinned rays should visit several leaves"
    for i in np.flatnonzero((n_r <= 64) & (n_full <= 64)):
        seen, ref = leaves_r[i, :n_r[i]].tolist(), leaves_full[i, :n_full[i]].tolist()
        assert len(set(seen)) == len(seen), f"R(0) entered a leaf twice: {seen}; {describe(r, i)}"
        assert set(seen) <= set(ref), f"R(0) visited leaves F did not: {seen} vs {ref}; {describe(r, i)}"


# ----------------------------------------------------------------------------- rays from inside

@pytest.mark.parametrize("key", SCENES, ids=[f"{m}-{p}" for m, p in SCENES])
def test_watertight_rays_from_inside_never_miss(key):
    r = inside(key)
    h = trace("F", key, 4, r)
    prim = np.asarray(h.prim)
    miss = np.flatnonzero(prim < 0)
    assert miss.size == 0, f"{miss.size} of {len(r)} rays from inside missed; first: {describe(r, miss[0])}"
    assert (r.kind == hc.KIND["vertex"]).sum() > 300 and (r.kind == hc.KIND["edge"]).sum() > 300
    assert np.all(np.asarray(h.t) > 0)


def test_rays_from_inside_are_aimed_exactly_at_vertices_where_float32_allows():
    key = ("torus", "offset-1e5")
    v, _ = geometry(*key)
    r = inside(key)
    exact = hc.exact_aim(r, v)
    assert exact[r.kind == hc.KIND["vertex"]].mean() > 0.99   # coordinates within a binade


# ----------------------------------------------------------------------------- F = R(k)

@pytest.mark.parametrize("width", [pytest.param(2, marks=pytest.mark.long), 8])
def test_restart_trail_equals_full_stack_bit_for_bit_on_hard_cases(width):
    for key in SWEEP:
        for r in (mixed(key),):
            ref = bits(trace("F", key, width, r))
            for k in KS:
                got = bits(trace(f"R{k}", key, width, r))
                for name, x, y in zip(("t", "prim", "u", "v"), got, ref):
                    bad = np.flatnonzero(x != y)
                    assert bad.size == 0, (f"{key} width {width}: R({k}) and F differ in {name} on "
                                           f"{bad.size} rays; first {describe(r, bad[0])}: "
                                           f"{x[bad[0]]!r} vs {y[bad[0]]!r}")


def test_hits_at_t_zero_are_positive_zero():
    """Ties at t = 0 (rays starting on the surface) between triangles that computed +0.0 and
    -0.0 made F and the brute force report different bits of t before t was canonicalised."""
    key = ("box", "identity")
    r = mixed(key)
    h = trace("F", key, 4, r)
    t = np.asarray(h.t)
    assert np.sum(t == 0) > 20
    assert not np.any(np.signbit(t[t == 0]))


# ----------------------------------------------------------------------------- invalid rays

def test_invalid_rays_miss_at_no_cost_and_empty_intervals_in_one_step():
    key = ("torus", "identity")
    v, _ = geometry(*key)
    r = _fit(hc.invalid_rays(v, N_RAYS, seed=14), 0)
    invalid = r.kind == hc.KIND["invalid"]
    assert invalid.sum() > 800
    for kind in ("F", "R0"):
        h = trace(kind, key, 4, r, **INSTRUMENTED)
        np.testing.assert_array_equal(np.asarray(h.prim), -1)
        assert np.all(np.asarray(h.t) == np.inf)
        assert np.all(np.asarray(h.u) == 0) and np.all(np.asarray(h.v) == 0)
        steps = np.asarray(h.stats.steps)
        assert steps[invalid].max() == 0, f"{kind}: an invalid ray took {steps[invalid].max()} steps"
        assert steps[~invalid].max() <= 1, f"{kind}: an empty interval took {steps[~invalid].max()} steps"
        assert not np.asarray(h.stats.exhausted).any()


@settings(max_examples=20)
@given(hs.invalid_rays(max_rays=64))
def test_property_invalid_rays_miss_at_no_cost(drawn):
    o, d, t0, t1, defects = drawn
    n = len(o)
    key = ("torus", "identity")
    pad = N_RAYS - n   # padded with NaN rays to the compiled shape
    r = hc.Rays(np.concatenate([o, np.full((pad, 3), np.nan)]).astype(np.float64),
                np.concatenate([d, np.ones((pad, 3))]).astype(np.float64),
                np.concatenate([t0, np.zeros(pad)]).astype(np.float64),
                np.concatenate([t1, np.full(pad, np.inf)]).astype(np.float64),
                np.full(N_RAYS, hc.KIND["invalid"], np.int8), np.full(N_RAYS, -1))
    for kind in ("F", "R0"):
        h = trace(kind, key, 4, r, **INSTRUMENTED)
        prim, steps = np.asarray(h.prim)[:n], np.asarray(h.stats.steps)[:n]
        assert np.all(prim == -1), f"{kind}: {defects[int(np.argmax(prim >= 0))]} ray hit"
        assert np.all(steps == 0), f"{kind}: {defects[int(np.argmax(steps > 0))]} ray took steps"


def test_subnormal_tmin_above_zero_tmax_is_an_empty_interval():
    """XLA's CPU backend reads subnormals as zero: a float compare would see [0, 0] (found by
    test_property_invalid_rays_miss_at_no_cost: the ray took 5 steps from inside the torus)."""
    o = np.zeros((N_RAYS, 3))
    d = np.tile([0.0, 0.0, 1.0], (N_RAYS, 1))
    t0 = np.full(N_RAYS, np.float32(1e-45), np.float64)
    t0[1::2] = 0.0
    t1 = np.zeros(N_RAYS)
    r = hc.Rays(o, d, t0, t1, np.full(N_RAYS, hc.KIND["invalid"], np.int8), np.full(N_RAYS, -1))
    for kind in ("F", "R0"):
        h = trace(kind, ("torus", "identity"), 4, r, **INSTRUMENTED)
        assert np.all(np.asarray(h.stats.steps)[0::2] == 0), kind
        assert np.any(np.asarray(h.stats.steps)[1::2] > 0), kind  # [0, 0] is a real interval


# ----------------------------------------------------------------------------- degenerate triangles

def test_degenerate_triangles_are_never_hit():
    """Triangles with a repeated vertex have exactly opposite edge functions (the same products),
    so det is 0 or the signs are mixed: never hit, by any ray. Exactly collinear vertices on a
    line parallel to an axis other than the ray's dominant one share their z and y (or x) after
    the shear: collinear in 2D too, never hit. (Collinear triangles on other lines are slivers
    after the shear's rounding and can be hit: see the issue report.)"""
    v, f, deg = degenerate_geometry()
    key = "degenerate"
    r = _fit(hc.degenerate_rays(v, f, deg, N_RAYS, seed=15), 1)
    first = len(f) - int(deg.sum())
    family = np.where(deg, (np.arange(len(f)) - first) % 3, -1)          # per face
    line_axis = np.argmax(np.ptp(v[f], axis=1), axis=1)                  # per face
    kz = np.argmax(np.abs(r.directions.astype(np.float32)), axis=1)      # per ray

    def provable(face, ray):
        return (family[face] == 0) | ((family[face] == 1) & (line_axis[face] != kz[ray]))

    rows = np.arange(len(r))
    aimed = provable(r.target, rows)
    assert (family[r.target] == 0).sum() > 200 and ((family[r.target] == 1) & aimed).sum() > 100
    # the triangle test alone, against the aimed triangle
    t = np.asarray(jax.jit(jax.vmap(lambda o, d, tr: intersect.triangles(
        intersect.make_ray(o, d, jnp.float32(0), jnp.float32(jnp.inf)), tr[None], "watertight")[0][0]))(
        jnp.asarray(r.origins, jnp.float32), jnp.asarray(r.directions, jnp.float32),
        jnp.asarray(v[f[r.target]], jnp.float32)))
    assert np.all(t[aimed] == np.inf)
    # and the traversals never return one
    for kind in ("F", "R0"):
        prim = np.asarray(trace(kind, key, 4, r).prim)
        hit = prim >= 0
        bad = np.flatnonzero(hit & provable(np.maximum(prim, 0), rows))
        assert bad.size == 0, f"{kind} returned degenerate triangle {prim[bad[0]]}: {describe(r, bad[0])}"
