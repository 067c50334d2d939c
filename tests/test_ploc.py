"""The PLOC builder (trail.build(..., method="ploc")): valid trees with exact boxes over every
width and leaf size, degenerate inputs, determinism, its nearest-neighbour search against brute
force, the depth fallback, its quality next to the binned SAH, and R(k) = F = brute force on
its trees, bit for bit."""

from __future__ import annotations

import functools
import importlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trail
from properties import harness, strategies
from trail import scene
from trail.bvh import LEAF

tb = importlib.import_module("trail.build")  # the module (trail.build is the function)


@functools.lru_cache(maxsize=None)
def bunny():
    return scene.load(scene.scene_path("bunny"))


def boxes(tri):
    return tri.min(axis=1), tri.max(axis=1)


def check_binary(b, lo, hi, max_leaf):
    """Every node before its children, children split their parent's range of ``perm``, leaves
    tile it with at most max_leaf primitives, and every box is the exact union of its
    primitives' boxes."""
    p = lo.shape[0]
    assert np.array_equal(np.sort(b.perm), np.arange(p))
    inner = b.left >= 0
    assert np.array_equal(inner, b.right >= 0)
    l, r = b.left[inner], b.right[inner]
    assert (l > np.flatnonzero(inner)).all() and (r > np.flatnonzero(inner)).all()
    kids = np.concatenate([l, r])
    assert np.unique(kids).size == kids.size and (kids > 0).all()  # a tree: one parent each
    assert (b.start[l] == b.start[inner]).all() and (b.start[r] == b.start[l] + b.count[l]).all()
    assert (b.count[l] + b.count[r] == b.count[inner]).all() and (b.count[l] > 0).all()
    leaves = np.flatnonzero(~inner)
    assert b.count[leaves].max() <= max_leaf and b.count[leaves].sum() == p
    for n in range(b.num_nodes):
        idx = b.perm[b.start[n]:b.start[n] + b.count[n]]
        assert np.array_equal(b.lo[n], lo[idx].min(axis=0)), n
        assert np.array_equal(b.hi[n], hi[idx].max(axis=0)), n


@pytest.mark.parametrize("top", [0, 64, tb.PLOC_TOP])
@pytest.mark.parametrize("max_leaf", [1, 3, 16])
def test_binary_tree_is_a_tree_over_ranges_with_exact_boxes(top, max_leaf):
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(700, 3, 3)).astype(np.float32)
    tri[:50] = tri[0]  # coincident triangles
    tri[50:80, 1] = tri[50:80, 0]  # zero area
    lo, hi = boxes(tri)
    b = tb.binary_ploc(lo, hi, max_leaf=max_leaf, top=top)
    check_binary(b, lo, hi, max_leaf)


def test_nearest_neighbour_is_the_smallest_union_within_the_radius():
    rng = np.random.default_rng(4)
    c = 200
    lo = rng.random((3, c)).astype(np.float32)
    hi = lo + (rng.random((3, c)) * 0.1).astype(np.float32)
    hi[:, 100:120] = hi[:, 100:101]  # equal distances: ties
    lo[:, 100:120] = lo[:, 100:101]
    for radius in (1, 3, 8):
        nn = tb._nearest(lo, hi, radius)
        for i in range(c):
            js = [j for j in range(i - radius, i + radius + 1) if 0 <= j < c and j != i]
            e = np.maximum(hi[:, [i]], hi[:, js]) - np.minimum(lo[:, [i]], lo[:, js])
            d = e[0] * e[1] + (e[0] + e[1]) * e[2]
            assert d[js.index(nn[i])] == d.min(), (radius, i)
        # mutual pairs exist: the smallest pair in the total order is always mutual
        assert (nn[nn] == np.arange(c)).any()


@pytest.mark.parametrize("max_leaf", [1, 2, 5, 16])
def test_max_leaf_respected(max_leaf):
    v, f = bunny()
    bvh = trail.build(v, f, 4, max_leaf=max_leaf, method="ploc")
    counts = np.asarray(bvh.count)[np.asarray(bvh.kind) == LEAF]
    assert counts.max() <= max_leaf and counts.sum() == f.shape[0]


def test_ploc_is_deterministic_and_not_the_default():
    v, f = bunny()
    one = trail.build(v, f, 6, method="ploc").to_numpy()
    two = trail.build(v.copy(), f.copy(), 6, method="ploc").to_numpy()
    sah = trail.build(v, f, 6).to_numpy()
    for key in one:
        assert np.array_equal(one[key], two[key]), key
    assert not np.array_equal(one["prim"], sah["prim"])


def test_ploc_small_and_degenerate_inputs():
    rng = np.random.default_rng(1)
    tri = rng.normal(size=(300, 3, 3))
    for n in (0, 1, 2, 3, 5, 33):
        bvh = tb.build_from_triangles(tri[:n], 4, method="ploc")
        assert bvh.num_triangles == n
    one = tb.build_from_triangles(tri[:1], 5, method="ploc")
    assert one.to_numpy()["kind"].tolist() == [[LEAF, 0, 0, 0, 0]]
    same = tb.build_from_triangles(np.repeat(tri[:1], 1000, axis=0), 4, max_leaf=3, method="ploc")
    counts = np.asarray(same.count)[np.asarray(same.kind) == LEAF]
    assert counts.sum() == 1000 and counts.max() <= 3
    flat = tri.copy()
    flat[:, 2] = flat[:, 0]  # every triangle has zero area
    flat[:, :, 2] = 0.0  # and they all lie in one plane: union areas tie often
    tb.build_from_triangles(flat, 8, method="ploc")
    dup = np.concatenate([tri[:40]] * 5)  # each triangle five times
    tb.build_from_triangles(dup, 3, max_leaf=2, method="ploc")


def test_float64_build():
    import jax

    v, f = bunny()
    with jax.enable_x64():
        bvh = trail.build(v, f, 8, dtype=np.float64, method="ploc")
    assert np.asarray(bvh.lo).dtype == np.float64
    assert np.array_equal(np.asarray(bvh.tri), v.astype(np.float64)[f[np.asarray(bvh.prim)]])


def test_a_tree_too_deep_for_the_trail_falls_back_to_the_binned_sah(monkeypatch):
    from tests.test_build import chain_binary

    monkeypatch.setattr(tb, "binary_ploc", lambda lo, hi, **kw: chain_binary(lo.shape[0] - 1))
    tri = np.random.default_rng(2).random((300, 3, 3))
    deep = tb.build_from_triangles(tri, 2, method="ploc")  # the chain: depth 299 > 256
    sah = tb.build_from_triangles(tri, 2, method="sah")
    for key, value in sah.to_numpy().items():
        assert np.array_equal(deep.to_numpy()[key], value), key


def test_ploc_quality_is_near_sah_on_the_bunny():
    """Measured on the bunny: binary SAH cost 28.27 against 27.11 for the binned SAH (+4.3%);
    the Morton builder's is 31.60."""
    v, f = bunny()
    lo, hi = boxes(v.astype(np.float32)[f])
    sah = tb.sah_cost(tb.binary_sah(lo.astype(np.float64), hi.astype(np.float64)))
    ploc = tb.sah_cost(tb.binary_ploc(lo, hi))
    assert ploc < 1.05 * sah and ploc < tb.sah_cost(tb.binary_morton(lo, hi))


def same_bits(a, b):
    for name in ("t", "prim", "u", "v"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8), err_msg=name)


@settings(max_examples=20)
@given(n=st.integers(1, 40), width=st.sampled_from((2, 3, 4, 8, 16)), k=st.sampled_from((0, 1, 5)),
       max_leaf=st.sampled_from((1, 2, 4, 16)), data=st.data())
def test_property_ploc_tree_gives_brute_force_bits(n, width, k, max_leaf, data):
    """Property: on any triangle soup (random, shared-vertex, grid, duplicate and degenerate
    triangles, at the scales trail.build accepts; small sizes) the PLOC BVH is valid, and R(k)
    and F on it return brute force's hits bit for bit. Preconditions: the scene inside
    trail.build.FLOAT32_RANGE (build refuses the rest); rays may be invalid."""
    scale = data.draw(st.sampled_from(strategies.BUILD_SCALES), label="scale")
    tri, _ = data.draw(strategies.triangle_sets(n, scale=scale), label="triangles")
    bvh = tb.build_from_triangles(tri, width, max_leaf=max_leaf, method="ploc")
    o, d, t0, t1, _ = data.draw(strategies.ray_sets(bvh, max_rays=12), label="rays")
    # the harness's programs (N and k traced: a handful of compiles for every width); the
    # public functions on PLOC trees: test_build.py's builder tests
    ref = harness.trace(bvh, o, d, algorithm="brute", tmin=t0, tmax=t1)
    same_bits(harness.trace(bvh, o, d, algorithm="restart", k=k, tmin=t0, tmax=t1), ref)
    same_bits(harness.trace(bvh, o, d, algorithm="full", tmin=t0, tmax=t1), ref)
