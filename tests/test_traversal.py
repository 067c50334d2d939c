"""R(k) against F against brute force on real meshes, bit for bit, and the public contract.

Each (width, k) pair is one compiled traversal, shared by the meshes: their BVHs are padded to
one layout per width (nodes, triangles and depth) and their rays have one shape, and each such
test checks every mesh, so the program is compiled once in the process that runs it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import trail
from hypothesis import given, settings
from trail import scene
from properties import harness, rays, strategies
from trail.bvh import next_bucket, pad

WIDTHS = (2, 4, 6, 16)  # 3 ... 16 at random: the property suite
KS = (0, 1, 5, 32)
N_RAYS = 1024
MESHES = ("bunny", "box")


@functools.lru_cache(maxsize=None)
def mesh(name):
    return scene.load(scene.scene_path(name))


@functools.lru_cache(maxsize=None)
def bvh_of(name, width):
    """The mesh's BVH padded to one layout per width (all MESHES share it: node and triangle rows,
    depth and max_leaf): one compile per traversal configuration instead of one per mesh."""
    built = {m: trail.build(*mesh(m), width=width) for m in MESHES}
    return pad(built[name], nodes=next_bucket(max(b.num_nodes for b in built.values())),
               triangles=next_bucket(max(b.num_triangles for b in built.values())),
               depth=max(b.depth for b in built.values()),
               max_leaf=max(b.max_leaf for b in built.values()))


@functools.lru_cache(maxsize=None)
def ray_set(name):
    v, f = mesh(name)
    n = N_RAYS // 4
    o1, d1 = rays.camera_rays(v, n, seed=1)
    o2, d2 = rays.random_rays(v, n, seed=2)
    # aimed: random origins towards random points on random triangles
    rng = np.random.default_rng(3)
    o3, _ = rays.random_rays(v, 2 * n, seed=4)
    w = rng.dirichlet(np.ones(3), 2 * n)
    target = np.einsum("nk,nkc->nc", w, v[f[rng.integers(0, len(f), 2 * n)]])
    d3 = target - o3
    return np.concatenate([o1, o2, o3]), np.concatenate([d1, d2, d3 / np.linalg.norm(d3, axis=1, keepdims=True)])


def assert_same_hit(a, b, what):
    for field in ("t", "prim", "u", "v"):
        x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        assert x.dtype == y.dtype and x.shape == y.shape, f"{what}: {field} {x.dtype}{x.shape} vs {y.dtype}{y.shape}"
        bad = np.flatnonzero(~((x == y) | (np.isnan(x) & np.isnan(y)) if x.dtype.kind == "f" else x == y))
        assert bad.size == 0, (f"{what}: {field} differs on {bad.size} rays, first ray {bad[0]}: "
                               f"{x[bad[0]]!r} vs {y[bad[0]]!r}")


@functools.lru_cache(maxsize=None)
def reference(name, width):
    o, d = ray_set(name)
    return trail.closest_hit_full_stack(bvh_of(name, width), o, d, stats=True)


def test_meshes_share_one_layout_per_width():
    # what lets each traversal below compile once for all MESHES
    from trail import buckets

    for width in WIDTHS:
        shapes = {m: buckets.shape_of(bvh_of(m, width)) for m in MESHES}
        assert len({tuple(sorted(x.items())) for x in shapes.values()}) == 1, (width, shapes)


@pytest.mark.parametrize("width", [2, pytest.param(4, marks=pytest.mark.long),
                                   pytest.param(6, marks=pytest.mark.long), 16])
def test_full_stack_equals_brute_force(width):
    for name in MESHES:
        o, d = ray_set(name)
        bvh = bvh_of(name, width)
        ref = reference(name, width)
        assert (np.asarray(ref.prim) >= 0).mean() > 0.5, f"the ray set should hit {name} often"
        assert_same_hit(ref, trail.closest_hit_brute_force(bvh, o, d), f"F vs brute force, {name} N={width}")
        assert_same_hit(ref, trail.closest_hit_full_stack(bvh, o, d, cull=True), f"F vs F+cull, {name} N={width}")


# every width with two stack sizes and every stack size at two widths (each pair is a compile of
# its own; the harness's properties draw N and k at random over 2 ... 16 and 0 ... 32)
LONG = pytest.mark.long


@pytest.mark.parametrize("width,k", [(2, 0), pytest.param(2, 32, marks=LONG), (4, 1),
                                     pytest.param(4, 5, marks=LONG), pytest.param(6, 0, marks=LONG),
                                     (6, 5), (16, 1), (16, 32)])
def test_restart_trail_equals_full_stack(width, k):
    for name in MESHES:
        o, d = ray_set(name)
        bvh = bvh_of(name, width)
        ref = reference(name, width)
        hit = trail.closest_hit(bvh, o, d, stack_size=k, stats=True)
        assert_same_hit(hit, ref, f"R({k}) vs F, {name} N={width}")
        s = hit.stats
        assert not bool(np.asarray(s.exhausted).any()), name
        assert int(np.asarray(s.max_stack).max()) <= k, name
        if k >= int(np.asarray(ref.stats.max_stack).max()):
            # the short stack never overflows: no restarts and F's steps exactly
            assert int(np.asarray(s.restarts).max()) == 0, name
            np.testing.assert_array_equal(np.asarray(s.steps), np.asarray(ref.stats.steps), err_msg=name)
        if k == 0:
            assert int(np.asarray(s.restarts).sum()) > 0, f"a stackless traversal must restart on {name}"


@pytest.mark.parametrize("cull,width,k", [("distance", 16, 5), ("parent", 2, 1),
                                          pytest.param("distance", 2, 1, marks=pytest.mark.long),
                                          pytest.param("parent", 16, 5, marks=pytest.mark.long)])
def test_stack_culling_variants_equal_full_stack(cull, width, k):
    o, d = ray_set("bunny")
    hit = trail.closest_hit(bvh_of("bunny", width), o, d, stack_size=k, cull=cull)
    assert_same_hit(hit, reference("bunny", width), f"R({k}, cull={cull}) vs F, N={width}")


@pytest.mark.parametrize("width,k", [(6, 2), pytest.param(16, 1, marks=pytest.mark.long)])
def test_fixed_interval_queries_visit_the_same_leaves_in_order(width, k):
    """any_hit and all_hits never shrink the interval: R(k) visits exactly F's leaves in F's order."""
    o, d = ray_set("bunny")
    bvh = bvh_of("bunny", width)
    a = trail.all_hits(bvh, o, d, stack_size=k, record=64)
    b = trail.all_hits(bvh, o, d, stack_size=None, record=64)
    assert int(np.asarray(b.record.n).max()) <= 64, "record capacity too small for this check"
    np.testing.assert_array_equal(np.asarray(a.n_hits), np.asarray(b.n_hits))
    np.testing.assert_array_equal(np.asarray(a.record.n), np.asarray(b.record.n))
    np.testing.assert_array_equal(np.asarray(a.record.leaves), np.asarray(b.record.leaves))
    x = trail.any_hit(bvh, o, d, stack_size=k)
    y = trail.any_hit(bvh, o, d, stack_size=None)
    assert_same_hit(x, y, f"any_hit R({k}) vs F")
    np.testing.assert_array_equal(np.asarray(x.prim) >= 0, np.asarray(a.n_hits) > 0)


@pytest.mark.parametrize("width,k", [(2, 0), (4, 1), (8, 3)])
def test_no_leaf_twice_and_subset_of_full_stack(width, k):
    o, d = ray_set("bunny")
    bvh = bvh_of("bunny", width)
    cap = 96
    r = trail.closest_hit(bvh, o, d, stack_size=k, record=cap)
    f = trail.closest_hit_full_stack(bvh, o, d, record=cap)
    rl, rn = np.asarray(r.record.leaves), np.asarray(r.record.n)
    fl, fn = np.asarray(f.record.leaves), np.asarray(f.record.n)
    assert rn.max() <= cap and fn.max() <= cap
    for i in range(len(o)):
        seq, ref = rl[i, : rn[i]], fl[i, : fn[i]]
        assert len(set(seq.tolist())) == len(seq), f"ray {i}: R({k}) visits a leaf twice: {seq}"
        pos = {leaf: j for j, leaf in enumerate(ref.tolist())}
        assert all(x in pos for x in seq), f"ray {i}: R({k}) visits a leaf F does not"
        idx = [pos[x] for x in seq]
        assert idx == sorted(idx), f"ray {i}: R({k})'s leaf order is not a subsequence of F's"


POOL_CALLS = {
    "F+cull": lambda b, o, d, **kw: trail.closest_hit_full_stack(b, o, d, cull=True, stats=True, **kw),
    "R(0)": lambda b, o, d, **kw: trail.closest_hit(b, o, d, stack_size=0, stats=True, record=8, **kw),
    "any R(1)": lambda b, o, d, **kw: trail.any_hit(b, o, d, stack_size=1, stats=True, **kw),
    "all R(2)": lambda b, o, d, **kw: trail.all_hits(b, o, d, stack_size=2, stats=True, **kw),
}


@pytest.mark.parametrize("call", [c if c in ("R(0)", "all R(2)") else pytest.param(c, marks=pytest.mark.long)
                                  for c in sorted(POOL_CALLS)])
def test_persistent_lanes_give_the_same_bits_and_counts_as_lockstep(call):
    """trail.lanes.run_pool (lanes refilled as rays finish; 256 lanes, so the leaf lanes are
    tested in batches of 32) against vmap in lockstep (lanes=0, every call's 1024 rays): the
    same step function, so every output must be equal: hits, n_hits, per-ray stats and visit
    records. Invalid rays (done before their first step) are mixed in."""
    o, d = ray_set("bunny")
    o = o.copy()
    o[::97] = np.nan
    bvh = bvh_of("bunny", 4)
    fn = POOL_CALLS[call]
    a, b = fn(bvh, o, d, lanes=0), fn(bvh, o, d, lanes=256)
    assert_same_hit(a, b, f"{call}: pool vs lockstep")
    for x, y in zip(jax.tree_util.tree_leaves((a.stats, a.record, a.n_hits)),
                    jax.tree_util.tree_leaves((b.stats, b.record, b.n_hits))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(np.asarray(a.stats.steps)[::97].max()) == 0


@settings(max_examples=8, deadline=None)
@given(case=strategies.cases(width=2, k=1, max_nodes=24, max_depth=8, max_rays=12)
       | strategies.cases(width=6, k=5, max_nodes=24, max_depth=8, max_rays=12))
def test_property_public_path_equals_harness_driver(case):
    """Property: the one step, driven two ways, on any generated tree and rays, gives the same
    bits, counts and visit records: the public traversal (width and k static, capacity k,
    persistent lanes with the leaf lanes in batches; 256 lanes over the case's rays repeated)
    and the harness's (width and k traced in one program of capacity 32 over a 16-wide padded
    tree, one ray per vmapped lane). Preconditions: none (invalid rays included)."""
    r = len(case.origins)
    reps = 1024 // r + 1
    o, d, t0, t1 = (np.tile(x, (reps,) + (1,) * (x.ndim - 1))[:1024 // r * r] for x in
                    (case.origins, case.directions, case.tmin, case.tmax))
    reps = len(o) // r
    got = trail.closest_hit(strategies.one_layout(case.bvh), o, d, stack_size=case.k, tmin=t0,
                            tmax=t1, stats=True, record=harness.RECORD, lanes=256)
    want = harness.trace(case.bvh, case.origins, case.directions, algorithm="restart", k=case.k,
                         tmin=case.tmin, tmax=case.tmax)
    for field in ("t", "prim", "u", "v"):
        x = np.asarray(getattr(got, field)).reshape(reps, r)
        y = np.asarray(getattr(want, field))
        assert x.dtype == y.dtype, field
        for copy in x:  # every copy of the rays, wherever the pool ran it
            np.testing.assert_array_equal(copy.view(np.uint8), y.view(np.uint8), err_msg=field)
    for name in ("steps", "leaves", "prim_tests", "restarts", "max_stack", "iterations", "exhausted"):
        x = np.asarray(getattr(got.stats, name)).reshape(reps, r)
        for copy in x:
            np.testing.assert_array_equal(copy, np.asarray(getattr(want.stats, name)), err_msg=name)
    for copy in np.asarray(got.record.leaves).reshape(reps, r, -1):
        np.testing.assert_array_equal(copy, want.leaves)
    for copy in np.asarray(got.record.n).reshape(reps, r):
        np.testing.assert_array_equal(copy, want.n_leaves)


def test_embree_agrees_on_camera_rays():
    from properties.oracle import Embree

    v, f = mesh("bunny")
    o, d = rays.camera_rays(v, 4096, seed=3)
    hit = trail.closest_hit(bvh_of("bunny", 6), o, d, stack_size=5)
    ref = Embree(v, f).closest_hit(o, d)
    p, q = np.asarray(hit.prim), np.asarray(ref.prim)
    np.testing.assert_array_equal(p >= 0, q >= 0)
    assert (p == q).mean() >= 0.999
    both = (p == q) & (p >= 0)
    np.testing.assert_allclose(np.asarray(hit.t)[both], np.asarray(ref.t)[both], rtol=1e-5)


# ---- the public contract: shapes, dtypes, jit, vmap, errors --------------------------------


def test_output_shapes_and_dtypes_on_every_path():
    bvh = bvh_of("bunny", 4)
    o, d = ray_set("bunny")
    o = o[:12].reshape(3, 4, 3)
    d = d[:12].reshape(3, 4, 3)
    for hit in (trail.closest_hit(bvh, o, d, stack_size=0), trail.closest_hit_full_stack(bvh, o, d),
                trail.closest_hit_brute_force(bvh, o, d), trail.any_hit(bvh, o, d),
                trail.all_hits(bvh, o, d)):
        assert hit.t.shape == hit.prim.shape == hit.u.shape == hit.v.shape == (3, 4)
        assert hit.t.dtype == jnp.float32 and hit.u.dtype == jnp.float32 and hit.prim.dtype == jnp.int32
        miss = np.asarray(hit.prim) < 0
        assert np.all(np.isinf(np.asarray(hit.t)[miss])) and np.all(np.asarray(hit.u)[miss] == 0)
        assert np.all(np.isfinite(np.asarray(hit.t)[~miss]))
    one = trail.closest_hit(bvh, o[0, 0], d[0, 0])
    assert one.t.shape == () and one.prim.shape == ()


def test_jit_vmap_and_user_code():
    bvh = bvh_of("bunny", 6)
    o, d = ray_set("bunny")
    eager = trail.closest_hit(bvh, o, d, stack_size=0)
    jitted = jax.jit(lambda o, d: trail.closest_hit(bvh, o, d, stack_size=0).t)(o, d)
    np.testing.assert_array_equal(np.asarray(jitted), np.asarray(eager.t))
    batched = jax.vmap(lambda o, d: trail.closest_hit(bvh, o, d, stack_size=0).prim)(
        o.reshape(8, -1, 3), d.reshape(8, -1, 3))
    np.testing.assert_array_equal(np.asarray(batched).reshape(-1), np.asarray(eager.prim))
    # the BVH is a pytree argument: a jitted function of (bvh, rays)
    f = jax.jit(lambda b, o, d: trail.closest_hit(b, o, d, stack_size=2).prim)
    np.testing.assert_array_equal(np.asarray(f(bvh, o, d)), np.asarray(eager.prim))
    # concrete rays closed over inside the caller's jit: staged into the caller's program, which
    # refuses an inner jit with compiler options unless trail sees that it is nested
    closed = jax.jit(lambda: trail.closest_hit(bvh, o, d, stack_size=0).t)()
    np.testing.assert_array_equal(np.asarray(closed), np.asarray(eager.t))
    shard = trail.shard_rays(trail.closest_hit, jax.make_mesh((1,), ("rays",)))
    inside = jax.jit(lambda o, d: shard(bvh, o, d, stack_size=0).t)(o, d)
    np.testing.assert_array_equal(np.asarray(inside), np.asarray(eager.t))


def test_no_recompile_for_same_shapes():
    from trail.api import _trace

    bvh = bvh_of("bunny", 6)
    o, d = ray_set("bunny")
    trail.closest_hit(bvh, o, d, stack_size=3)
    before = _trace._cache_size()
    trail.closest_hit(bvh, o + 1e-3, d, stack_size=3)
    trail.closest_hit(bvh, np.asarray(o, np.float32), d, stack_size=3)
    assert _trace._cache_size() == before


def test_float64_under_x64():
    v, f = mesh("bunny")
    o, d = ray_set("bunny")
    with jax.enable_x64(True):
        bvh = trail.build(v, f, width=4, dtype=np.float64)
        a = trail.closest_hit(bvh, o, d, stack_size=1)
        b = trail.closest_hit_full_stack(bvh, o, d)
        c = trail.closest_hit_brute_force(bvh, o, d)
        assert a.t.dtype == jnp.float64
        assert_same_hit(a, b, "float64 R(1) vs F")
        assert_same_hit(a, c, "float64 R(1) vs brute force")
        assert_same_hit(a, trail.closest_hit(bvh, o, d, stack_size=1, lanes=64), "float64 pool")
        agree = (np.asarray(a.prim) == np.asarray(reference("bunny", 4).prim)).mean()
    assert agree > 0.99


def test_tmin_tmax_per_ray():
    bvh = bvh_of("bunny", 6)
    o, d = ray_set("bunny")
    ref = reference("bunny", 6)
    t = np.asarray(ref.t)
    hit = np.isfinite(t)
    # an interval that ends just before the closest hit finds nothing closer
    cut = trail.closest_hit(bvh, o, d, tmax=np.where(hit, t * 0.999, np.inf).astype(np.float32))
    # (no hit can be closer than the closest one)
    np.testing.assert_array_equal(np.asarray(cut.prim)[hit & (t > 0)], -1)
    # an interval starting past the closest hit finds a farther one or none
    beyond = trail.closest_hit(bvh, o, d, tmin=np.where(hit, t * 1.001, 0).astype(np.float32))
    tb = np.asarray(beyond.t)
    assert np.all(tb[hit] > t[hit])
    bf = trail.closest_hit_brute_force(bvh, o, d, tmin=np.where(hit, t * 1.001, 0).astype(np.float32))
    assert_same_hit(beyond, bf, "R(5) vs brute force with per-ray tmin")


def test_nan_inf_rays_miss_without_hanging():
    bvh = bvh_of("bunny", 6)
    o, d = ray_set("bunny")
    o, d = o[:8].copy(), d[:8].copy()
    o[0, 0] = np.nan
    d[1, 1] = np.nan
    o[2, 2] = np.inf
    d[3, 0] = -np.inf
    d[4] = 0.0
    tmin = np.zeros(8, np.float32)
    tmin[5] = np.nan
    tmax = np.full(8, np.inf, np.float32)
    tmax[6], tmin[6] = 1.0, 2.0  # empty interval
    tmax[7] = np.nan
    for k in (0, 5):
        h = trail.closest_hit(bvh, o, d, stack_size=k, tmin=tmin, tmax=tmax, stats=True)
        np.testing.assert_array_equal(np.asarray(h.prim), -1)
        assert np.all(np.isinf(np.asarray(h.t)))
        assert int(np.asarray(h.stats.steps).max()) == 0, "an invalid ray costs no traversal step"


def test_degenerate_triangles_are_never_hit():
    tri = np.array([[[0, 0, 0], [0, 0, 0], [1, 1, 0]],  # two equal vertices
                    [[0, 0, 0], [1, 0, 0], [2, 0, 0]],  # collinear, along the ray's view
                    [[-1, -1, 1], [1, -1, 1], [0, 1, 1]]], np.float32)  # a real one behind them
    bvh = trail.from_topology([(0, 1), (2,)], tri)
    o = np.array([[0.5, 0.5, -1], [1.0, 0.0, -1], [0.0, 0.0, -1]], np.float32)
    d = np.array([[0, 0, 1]] * 3, np.float32)
    for h in (trail.closest_hit(bvh, o, d, stack_size=0), trail.closest_hit_brute_force(bvh, o, d)):
        assert set(np.asarray(h.prim).tolist()) <= {2, -1}
        assert int(np.asarray(h.prim)[2]) == 2


BAD_CALLS = [
    ("origins-not-3", lambda b, o, d: trail.closest_hit(b, o[:, :2], d), "origins must have shape"),
    ("shape-mismatch", lambda b, o, d: trail.closest_hit(b, o[:3], d[:4]), "differs from directions"),
    ("int-origins", lambda b, o, d: trail.closest_hit(b, o.astype(np.int32), d), "floating point"),
    ("stack-33", lambda b, o, d: trail.closest_hit(b, o, d, stack_size=33), "stack_size=33"),
    ("stack-neg", lambda b, o, d: trail.closest_hit(b, o, d, stack_size=-1), "stack_size=-1"),
    ("stack-float", lambda b, o, d: trail.closest_hit(b, o, d, stack_size=2.5), "stack_size=2.5"),
    ("stack-bool", lambda b, o, d: trail.closest_hit(b, o, d, stack_size=True), "stack_size=True"),
    ("cull", lambda b, o, d: trail.closest_hit(b, o, d, cull="sometimes"), "cull='sometimes'"),
    ("full-cull", lambda b, o, d: trail.closest_hit_full_stack(b, o, d, cull="distance"), "cull='distance'"),
    ("intersector", lambda b, o, d: trail.closest_hit(b, o, d, intersector="fast"), "intersector='fast'"),
    ("tmax-shape", lambda b, o, d: trail.closest_hit(b, o, d, tmax=np.ones(3)), "tmax must be"),
    ("record", lambda b, o, d: trail.closest_hit(b, o, d, record=-2), "record=-2"),
    ("not-a-bvh", lambda b, o, d: trail.closest_hit(np.zeros(3), o, d), "must be a trail.BVH"),
    ("lanes-neg", lambda b, o, d: trail.closest_hit(b, o, d, lanes=-1), "lanes=-1"),
    ("lanes-float", lambda b, o, d: trail.closest_hit(b, o, d, lanes=8.0), "lanes=8.0"),
]


@pytest.mark.parametrize("call,message", [c[1:] for c in BAD_CALLS], ids=[c[0] for c in BAD_CALLS])
def test_bad_arguments_raise_clear_errors(call, message):
    o, d = ray_set("bunny")
    with pytest.raises((ValueError, TypeError), match=message.replace("(", r"\(").replace("[", r"\[")):
        call(bvh_of("bunny", 4), o[:16], d[:16])


@pytest.mark.parametrize("width", (1, 17))
def test_bad_width_refused_at_build(width):
    v, f = mesh("box")
    with pytest.raises(ValueError, match=f"width={width}"):
        trail.build(v, f, width=width)


def test_tree_too_deep_for_the_trail_is_refused():
    width = 16
    limit = trail.max_depth(width)
    tree = (0,)
    for _ in range(limit + 1):
        tree = [tree] + [None] * (width - 1)
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32)
    with pytest.raises(ValueError, match=rf"depth {limit + 1}.*{limit}"):
        trail.from_topology(tree, tri)
