"""The compiled build loops (trail.build_kernels) against the numpy reference paths they replace:
the same binary tree and the same wide tree, field for field, on the shared meshes and on
generated triangle soups (coincident centroids, flat axes and duplicate triangles included)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

from trail import build_kernels
from trail.scene import shared_scenes

tb = importlib.import_module("trail.build")  # the module (trail.build is the function)
BINARY_FIELDS = ("lo", "hi", "left", "right", "start", "count", "perm")
WIDE_FIELDS = ("lo", "hi", "kind", "index", "count")


def assert_same_binary(a, b):
    # equal values: where -0.0 and +0.0 tie for a box's minimum, either may be kept (numpy's own
    # reductions do not fix which); nothing downstream tells them apart
    assert a.levels == b.levels
    for f in BINARY_FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape, f
        assert np.array_equal(x, y), f


def assert_same_wide(a, b):
    assert a.depth == b.depth
    for f in WIDE_FIELDS:
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        assert x.shape == y.shape, f
        assert np.array_equal(x, y), f  # float fields: no NaN, and min/max keep signs of zeros


def boxes(tri):
    return tri.min(axis=1), tri.max(axis=1)


MESHES = [p for p in shared_scenes() if p.name in ("bunny.ply", "counter.unitsmm.STL", "fandisk.obj")]


@pytest.mark.parametrize("path", MESHES, ids=lambda p: p.name)
def test_compiled_binned_sah_and_collapse_give_the_reference_trees_on_shared_meshes(path):
    # counter (83,750 triangles) runs levels of several 16,384-item chunks, whose shifted sweeps
    # the kernel reproduces; the float32 boxes go in as build() passes them
    mesh = trimesh.load(path, force="mesh")
    tri = np.asarray(mesh.vertices, np.float32)[np.asarray(mesh.faces)]
    lo, hi = boxes(tri)
    for max_leaf, bins in ((4, 16), (1, 7), (16, 64)):
        ref = tb.binary_sah(lo.astype(np.float64), hi.astype(np.float64), max_leaf=max_leaf,
                            bins=bins, compiled=False)
        fast = tb.binary_sah(lo, hi, max_leaf=max_leaf, bins=bins)
        assert_same_binary(ref, fast)
    for width in (2, 3, 6, 8, 16):
        assert_same_wide(tb.collapse(ref, width, compiled=False), tb.collapse(fast, width))


def test_build_uses_the_compiled_loops_and_gives_the_reference_bvh(monkeypatch):
    path = next((p for p in MESHES if p.name == "bunny.ply"), None)
    if path is None:
        pytest.skip("bunny.ply is not among the shared scenes")
    mesh = trimesh.load(path, force="mesh")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    fast = tb.build(v, f, 6).to_numpy()
    for kernel in ("triangles", "scene_bounds", "geometry", "levels", "node_boxes", "open_area",
                   "collapse"):
        monkeypatch.setattr(build_kernels, kernel, None)  # compiled=False must not need them
    slow = tb.build(v, f, 6, compiled=False).to_numpy()
    for key in fast:
        assert np.array_equal(fast[key], slow[key]), key


@st.composite
def soups(draw):
    """Triangle soups of 1 ... 300 triangles on a coarse grid (many coincident centroids, equal
    boxes and flat axes), at a drawn scale and offset, some with -0.0 beside +0.0, as float32."""
    n = draw(st.integers(1, 300))
    grid = draw(st.sampled_from((1, 2, 3, 8, 1000)))
    flat = draw(st.sampled_from((None, 0, 1, 2)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    v = rng.integers(0, grid + 1, size=(n, 3, 3)).astype(np.float64) / grid
    if flat is not None:
        v[..., flat] = 0.5
    dup = draw(st.integers(0, n - 1))
    v[:dup] = v[n - dup:] if dup else v[:0]  # repeated triangles
    scale = draw(st.sampled_from((1e-6, 1.0, -1.0, 3e4)))
    offset = draw(st.sampled_from((0.0, -7.5, 1e3)))
    v = v * scale + offset
    if draw(st.booleans()):  # -0.0 beside +0.0
        v = np.where((v == 0) & (rng.random(v.shape) < 0.5), -0.0, v)
    return v.astype(np.float32)


@settings(max_examples=60, deadline=None)
@given(tri=soups(), max_leaf=st.sampled_from((1, 2, 4, 16)), bins=st.sampled_from((2, 3, 16)),
       chunk=st.sampled_from((4, 37, 1 << 14)), width=st.sampled_from((2, 4, 16)))
def test_property_compiled_loops_equal_the_numpy_reference(tri, max_leaf, bins, chunk, width):
    # a small chunk makes every level run as several runs of whole nodes, whose shifted sweeps
    # round differently; the compiled loop must follow them
    lo, hi = boxes(tri)
    old = tb.SPLIT_CHUNK
    try:
        tb.SPLIT_CHUNK = chunk
        ref = tb.binary_sah(lo.astype(np.float64), hi.astype(np.float64), max_leaf=max_leaf,
                            bins=bins, compiled=False)
        fast = tb.binary_sah(lo, hi, max_leaf=max_leaf, bins=bins)
    finally:
        tb.SPLIT_CHUNK = old
    assert_same_binary(ref, fast)
    assert_same_wide(tb.collapse(ref, width, compiled=False), tb.collapse(fast, width))
    t, blo, bhi = build_kernels.triangles(tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3))
    assert np.array_equal(t, tri) and np.array_equal(blo, lo) and np.array_equal(bhi, hi)


def test_the_chunked_sweeps_matter():
    # why the kernel follows the numpy path's runs: on fandisk, runs of 4 items give another
    # tree than runs of 16,384 (the shifts round differently), and the kernel gives each one
    path = next((p for p in MESHES if p.name == "fandisk.obj"), None)
    if path is None:
        pytest.skip("fandisk.obj is not among the shared scenes")
    mesh = trimesh.load(path, force="mesh")
    lo, hi = boxes(np.asarray(mesh.vertices, np.float32)[np.asarray(mesh.faces)])
    a = tb.binary_sah(lo, hi)
    old = tb.SPLIT_CHUNK
    try:
        tb.SPLIT_CHUNK = 4
        b = tb.binary_sah(lo, hi)
        c = tb.binary_sah(lo, hi, compiled=False)
    finally:
        tb.SPLIT_CHUNK = old
    assert_same_binary(b, c)
    assert not all(np.array_equal(getattr(a, f), getattr(b, f)) for f in BINARY_FIELDS)


def test_meshes_of_new_sizes_compile_nothing_new():
    # a dataset loop over meshes must not compile per mesh: one specialisation per float dtype
    import trimesh as tm

    for sub in range(5):
        m = tm.creation.icosphere(subdivisions=sub)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        for width in (2, 6):
            tb.build(v, f, width, check=False)
        lo, hi = boxes(v[f])  # float64 boxes: the other specialisation
        tb.collapse(tb.binary_sah(lo, hi), 4)
    for kernel in (build_kernels.geometry, build_kernels.levels, build_kernels.node_boxes,
                   build_kernels.collapse, build_kernels.triangles, build_kernels.scene_bounds,
                   build_kernels.open_area):
        assert len(kernel.signatures) <= 2, (kernel, kernel.signatures)
