"""Bounded compiles (trail.buckets): the public functions trace a BVH and rays padded into a few
bucket shapes; the same bits as unpadded, and no new compile for a mesh of a size already seen."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

import trail
from properties import strategies
from properties.compiles import counting_compiles, map_count
from trail import api, buckets
from trail.bvh import levels_per_word, max_depth, next_bucket, pad, trail_words
from trail.compressed import compress

QUERY_OF = {"closest": trail.closest_hit, "any": trail.any_hit, "all": trail.all_hits}


def unpadded(bvh, o, d, t0, t1, *, algorithm, k=0, cull="none", query="closest"):
    """The traversal program on the BVH and rays exactly as given (no bucket)."""
    return api._trace(bvh, jnp.asarray(o), jnp.asarray(d), jnp.asarray(t0), jnp.asarray(t1),
                      algorithm=algorithm, k=k, cull=False if algorithm == "full" else cull,
                      intersector="watertight", query=query,
                      stats=algorithm != "brute", record=0, lanes=0)


def assert_same_bits(a, b):
    for name in ("t", "prim", "u", "v"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8), err_msg=name)
    if a.stats is not None:
        for name, x, y in zip(a.stats._fields, a.stats, b.stats):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    if a.n_hits is not None:
        np.testing.assert_array_equal(np.asarray(a.n_hits), np.asarray(b.n_hits))


def test_next_bucket_sizes():
    assert [next_bucket(n) for n in (0, 1, 8, 9, 100, 1024, 1025)] == [8, 8, 8, 16, 128, 1024, 2048]
    assert [next_bucket(n, minimum=16, per_octave=4) for n in (1, 17, 21, 600, 1025)] == [16, 20, 24, 640, 1280]
    for n in range(1, 3000):  # at most 25% padding with four buckets per octave
        b = next_bucket(n, minimum=1, per_octave=4)
        assert n <= b <= max(n * 1.25, 8) and b == next_bucket(b, minimum=1, per_octave=4)
    with pytest.raises(ValueError, match=r"per_octave=3 must be a power of two"):
        next_bucket(5, per_octave=3)


def test_depth_bucket_rounds_up_to_the_step_within_the_trail():
    """The depth bucket is the next multiple of DEPTH_STEP, unless the trail's words or the
    width's depth limit end first: a static int (it sizes F's stack and the iteration caps), so
    trees of nearby depths share one program. Padding changes no bit, so only this test and the
    compile counts below notice a depth bucket that stops rounding."""
    v, f = trail.load("bunny")
    seen = set()
    for width in (2, 3, 4, 6, 8, 16):
        bvh = trail.build(v, f, width=width)
        d = buckets.shape_of(bvh)["depth"]
        cap = min(max_depth(width), trail_words(width, bvh.depth) * levels_per_word(width))
        assert type(d) is int and bvh.depth <= d < bvh.depth + buckets.DEPTH_STEP, (width, bvh.depth, d)
        assert d % buckets.DEPTH_STEP == 0 or d == max(cap, bvh.depth), (width, bvh.depth, d, cap)
        seen.add(bvh.depth % buckets.DEPTH_STEP)
    assert seen != {0}, "some tree's depth must be off the step for the rounding to show"


def test_bucket_shape_and_validity():
    v, f = trail.load("bunny")
    bvh = trail.build(v, f, width=6)
    b = buckets.bucket(bvh)
    assert buckets.bucket(bvh) is b  # made once per BVH
    assert b.num_nodes == next_bucket(bvh.num_nodes) and b.num_triangles == next_bucket(bvh.num_triangles)
    assert b.trail_words == bvh.trail_words and b.depth >= bvh.depth and b.max_leaf == 4
    trail.validate(b)  # a padded BVH is a valid BVH (padding rows EMPTY, prim -1)
    assert buckets.bucket(b) is b
    with pytest.raises(ValueError, match=r"is smaller than the BVH"):
        pad(bvh, depth=bvh.depth - 1)


@pytest.mark.parametrize("width", [pytest.param(2, marks=pytest.mark.long), 6])
def test_padding_same_bits_on_bunny(width):
    from properties import rays

    v, f = trail.load("bunny")
    bvh = trail.build(v, f, width=width)
    o, d = (x.astype(np.float32) for x in rays.camera_rays(v, 300, seed=width))
    t0, t1 = np.zeros(300, np.float32), np.full(300, np.inf, np.float32)
    paths = (  # the any-hit and all-hits queries: test_padding_same_bits_property
        ("restart", 5, "closest", lambda: trail.closest_hit(bvh, o, d, stack_size=5, stats=True)),
        ("full", 0, "closest", lambda: trail.closest_hit_full_stack(bvh, o, d, stats=True)))
    # R(5) and F on both trees (width 2: depth padding within its trail words); the leading shapes
    # and the compressed format at width 6 (each path is a compile of its own)
    refs = {}
    for algorithm, k, query, public in paths:
        ref = refs[algorithm, k, query] = unpadded(bvh, o, d, t0, t1, algorithm=algorithm, k=k, query=query)
        got = public()
        assert_same_bits(got, ref)
        assert not np.asarray(got.stats.exhausted).any()
    if width != 6:
        return
    # a leading shape [3, 100] and the compressed format go through the same buckets
    got = trail.closest_hit(bvh, o.reshape(3, 100, 3), d.reshape(3, 100, 3), stack_size=5)
    assert got.t.shape == (3, 100) and got.prim.dtype == jnp.int32
    r5 = refs["restart", 5, "closest"]
    np.testing.assert_array_equal(np.asarray(got.prim).ravel(), np.asarray(r5.prim))
    np.testing.assert_array_equal(np.asarray(got.t).ravel().view(np.uint32), np.asarray(r5.t).view(np.uint32))
    c = compress(bvh)
    assert buckets.bucket(c).num_nodes == next_bucket(c.num_nodes)
    assert_same_bits(trail.closest_hit(c, o, d, stack_size=5, stats=True),
                     unpadded(c, o, d, t0, t1, algorithm="restart", k=5))


@settings(max_examples=2)
@given(case=strategies.cases(max_nodes=24, max_rays=12),
       query=st.sampled_from(("closest", "any", "all")))
def test_padding_same_bits_property(case, query):
    """Property: on any generated tree and rays, the public (bucketed) traversals return the
    bits, and the counts, of the same program run on the unpadded arrays: R(k), F, brute force.
    Preconditions: none (invalid rays included)."""
    bvh, k = case.bvh, case.k
    o, d, t0, t1 = case.origins, case.directions, case.tmin, case.tmax
    kw = dict(tmin=t0, tmax=t1, stats=True)
    assert_same_bits(QUERY_OF[query](bvh, o, d, stack_size=k, **kw),
                     unpadded(bvh, o, d, t0, t1, algorithm="restart", k=k, query=query))
    if query == "closest":
        assert_same_bits(trail.closest_hit_full_stack(bvh, o, d, **kw),
                         unpadded(bvh, o, d, t0, t1, algorithm="full"))
        assert_same_bits(trail.closest_hit_brute_force(bvh, o, d, tmin=t0, tmax=t1),
                         unpadded(bvh, o, d, t0, t1, algorithm="brute"))


def _sphere_cut(n_faces, *, subdivisions=3):
    """The first n_faces faces of an icosphere: meshes of any size, similar in shape."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices), np.asarray(m.faces)[:n_faces]


def _rays(n=64, seed=0):
    rng = np.random.default_rng(seed)
    o = np.tile(np.array([[0.05, 0.1, -3.0]], np.float32), (n, 1))
    d = (rng.normal(0, 0.15, (n, 3)) + [0, 0, 1]).astype(np.float32)
    return o, d


def test_second_mesh_of_a_seen_size_compiles_nothing():
    o, d = _rays()
    first = trail.build(*_sphere_cut(900), width=4)
    second = next(b for b in (trail.build(*_sphere_cut(n), width=4) for n in range(890, 600, -10))
                  if buckets.shape_of(b) == buckets.shape_of(first))  # another size, same bucket
    assert (first.num_triangles, first.num_nodes) != (second.num_triangles, second.num_nodes)
    trail.closest_hit(first, o, d, stack_size=5).t.block_until_ready()
    with counting_compiles() as log:
        hit = trail.closest_hit(second, o, d, stack_size=5)
        hit.t.block_until_ready()
        trail.closest_hit(second, o[:60], d[:60], stack_size=5).t.block_until_ready()  # 60 -> 64 rays
    assert log.compiled == [], log.compiled
    assert_same_bits(hit, unpadded(second, o, d, np.zeros(64, np.float32),
                                   np.full(64, np.inf, np.float32), algorithm="restart", k=5))


def test_forty_meshes_compile_a_handful():
    """40 meshes of distinct sizes (300 ... 1260 triangles) in one process, R(5) and F on each:
    the programs compiled are a few per size bucket, not two per mesh, and the memory maps
    stop growing once the buckets are warm."""
    o, d = _rays()
    sizes = np.linspace(300, 1260, 40).astype(int)
    assert len(set(sizes)) == 40
    bvhs = [trail.build(*_sphere_cut(int(n)), width=4) for n in sizes]
    assert len({b.num_triangles for b in bvhs}) == 40
    shapes = {tuple(sorted(buckets.shape_of(b).items())) for b in bvhs}
    maps = [map_count()]
    with counting_compiles() as log:
        for b in bvhs:
            trail.closest_hit(b, o, d, stack_size=5).t.block_until_ready()
            trail.closest_hit_full_stack(b, o, d).t.block_until_ready()
            maps.append(map_count())
    names = log.compiled
    assert set(names) <= {"jit(_trace)"}, names
    assert len(names) <= 2 * len(shapes) and len(shapes) <= 6, (len(names), shapes)
    # about 380 maps per compiled program on CI (the lanes-minor programs, with the leaf batches
    # and the root-miss shortcut, are larger than the first ones, which took about 200; the issue
    # measured 411 per mesh for R(5) and F): the maps grow with the programs, not with the meshes
    grown = maps[-1] - maps[0]
    assert grown < 500 * max(1, len(names)) and grown < 40 * 411 // 4, (grown, len(names))
    print(f"40 meshes: {len(shapes)} buckets, {len(names)} compiles, {grown} new memory maps")
