"""trail.refit: the same tree, new boxes; valid, and R(k) on it is brute force on the moved mesh."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import trail
from properties import harness, strategies
from trail import buckets
from trail.topology import from_topology

FIELDS = ("lo", "hi", "tri", "kind", "index", "count", "prim")


def same_bits(a, b):
    for name in ("t", "prim", "u", "v"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8), err_msg=name)


@pytest.mark.parametrize("width", [2, 6])
def test_refit_of_unmoved_vertices_is_the_build(width):
    v, f = trail.load("fandisk")
    bvh = trail.build(v, f, width=width)
    again = trail.refit(bvh, v, f)
    for name in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(again, name)), np.asarray(getattr(bvh, name)),
                                      err_msg=name)
    assert (again.width, again.depth, again.max_leaf) == (bvh.width, bvh.depth, bvh.max_leaf)


def test_refit_moved_mesh_is_valid_and_exact():
    from properties import rays

    v, f = trail.load("bunny")
    bvh = trail.build(v, f, width=6)
    rng = np.random.default_rng(3)
    scale = np.ptp(v, axis=0).max()
    moved = v + rng.normal(0, 0.02 * scale, v.shape)  # large: triangles cross their old boxes
    r = trail.refit(bvh, moved, f)
    trail.validate(r)
    np.testing.assert_array_equal(np.asarray(r.kind), np.asarray(bvh.kind))
    np.testing.assert_array_equal(np.asarray(r.index), np.asarray(bvh.index))
    o, d = (x.astype(np.float32) for x in rays.camera_rays(moved, 256, seed=1))
    ref = trail.closest_hit_brute_force(trail.build(moved, f, width=6), o, d)
    for k in (0, 5):
        same_bits(trail.closest_hit(r, o, d, stack_size=k), ref)
    same_bits(trail.closest_hit_full_stack(r, o, d), ref)
    # the soup form, and a bucketed BVH, give the same boxes
    soup = trail.refit(bvh, moved[f])
    np.testing.assert_array_equal(np.asarray(soup.lo), np.asarray(r.lo))
    padded = trail.refit(buckets.bucket(bvh), moved, f)
    trail.validate(padded)
    assert buckets.bucket(padded) is padded
    np.testing.assert_array_equal(np.asarray(padded.lo)[:bvh.num_nodes], np.asarray(r.lo))


@settings(max_examples=12)
@given(case=strategies.cases(max_nodes=24, max_rays=12, geometry="random"),
       seed=st.integers(0, 2**32 - 1), size=st.sampled_from((1e-3, 0.1, 1.0)), data=st.data())
def test_refit_property_matches_brute_force(case, seed, size, data):
    """Property: for any tree (tight or loose boxes) over a triangle soup and random per-vertex
    displacements, the refit BVH is valid and R(k) and F on it return, bit for bit, brute
    force on the moved triangles. Preconditions: none on the displacement (triangles may move
    anywhere, flip or collapse); the rays are drawn for the moved BVH."""
    tris = case.triangles
    ext = float(np.ptp(tris.reshape(-1, 3).astype(np.float64), axis=0).max()) or 1.0
    rng = np.random.default_rng(seed)
    moved = (tris + rng.normal(0, size * ext, tris.shape)).astype(np.float32)
    r = trail.refit(case.bvh, moved)
    trail.validate(r)
    o, d, t0, t1, _ = data.draw(strategies.ray_sets(r, max_rays=12), label="rays for the moved BVH")
    # the reference BVH comes from the topology (any scale), not from refit's own triangles
    # (the harness's programs, N and k traced: a handful of compiles for every tree; the public
    # functions on refit BVHs: the tests above)
    ref = harness.trace(from_topology(case.tree, moved, width=case.width), o, d, algorithm="brute",
                        tmin=t0, tmax=t1)
    same_bits(harness.trace(r, o, d, algorithm="restart", k=case.k, tmin=t0, tmax=t1), ref)
    same_bits(harness.trace(r, o, d, algorithm="full", tmin=t0, tmax=t1), ref)


BAD = [
    ("soup-shape", lambda v, f: (v[f][:, :2],), r"vertices must have shape \[F, 3, 3\]"),
    ("vertex-shape", lambda v, f: (v[:, :2], f), r"vertices must have shape \[V, 3\]"),
    ("face-range", lambda v, f: (v[:10], f), r"faces\[\d+, \d\]=\d+ is outside 0\.\.\.9"),
    ("too-few-faces", lambda v, f: (v, f[:5]), r"faces has 5 rows but the BVH holds primitive ids up to"),
    ("nan", lambda v, f: (np.where(np.arange(v.size).reshape(v.shape) == 4, np.nan, v), f),
     r"vertices\[1\]=.* is not finite"),
]


@pytest.mark.parametrize("make, message", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_refit_bad_arguments(make, message):
    v, f = trail.load("box")
    bvh = trail.build(v, f, width=4)
    with pytest.raises(ValueError, match=message):
        trail.refit(bvh, *make(v, f))
