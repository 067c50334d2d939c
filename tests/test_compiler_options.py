"""The XLA options of trail's own programs (trail.api.COMPILER_OPTIONS) change the speed, never a
bit: the public traversal compiled with them and with XLA's defaults returns the same t, prim,
u, v, hit counts and per-ray stats, on hard cases (closed meshes at offsets and scales, rays
from inside through vertices and edges, axis-parallel, grazing and invalid rays) and on
generated trees."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from properties import hard_cases as hc
from properties import strategies
from trail import api, buckets, scene

STATIC = ("algorithm", "k", "cull", "intersector", "query", "stats", "record", "lanes")
DEFAULTS = jax.jit(api._trace.__wrapped__, static_argnames=STATIC)  # XLA's own options


def both(bvh, o, d, t0, t1, **config):
    bvh = buckets.bucket(bvh)
    (o, d, t0, t1), _ = buckets.rays(o, d, t0, t1)
    config = dict(dict(cull="none", intersector="watertight", query="closest", stats=True, record=0,
                       lanes=256), **config)
    return api._trace(bvh, o, d, t0, t1, **config), DEFAULTS(bvh, o, d, t0, t1, **config)


def assert_same_bits(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8))


def test_same_bits_as_xla_defaults_on_hard_cases():
    import trail

    v, f = scene.load("box")
    for placement in ("identity", "offset-1e5", "scale-1e-6"):  # of hc.TRANSFORMS
        vv = hc.as_dtype(hc.transform(v, **hc.TRANSFORMS[placement]))
        bvh = trail.build(vv, f, width=6)
        rays = hc.concat(hc.inside_rays(vv, f, 512, seed=1), hc.axis_rays(vv, 256, seed=2),
                         hc.face_rays(vv, f, 256, seed=3), hc.invalid_rays(vv, 64, seed=4))
        args = (rays.origins, rays.directions, rays.tmin.astype(np.float32), rays.tmax.astype(np.float32))
        configs = [dict(algorithm="restart", k=5), dict(algorithm="full", k=0, cull=False)]
        if placement == "identity":  # the all-hits query once (one more program)
            configs.append(dict(algorithm="restart", k=5, query="all"))
        for config in configs:
            assert_same_bits(*both(bvh, *args, **config))


@pytest.mark.long  # the hard cases above run in CI
@settings(max_examples=10, deadline=None)
@given(case=strategies.cases(width=6, k=5, max_nodes=24, max_depth=8, max_rays=12))
def test_property_same_bits_as_xla_defaults(case):
    """Property: on any generated tree and rays (invalid ones included), R(5) and F compiled with
    trail's options return the bits and counts of the same programs with XLA's defaults.
    Preconditions: none."""
    bvh = strategies.one_layout(case.bvh)  # one program per configuration for every tree
    # 512 rays, the case's repeated: the persistent lanes run, and test the leaves in batches
    args = tuple(np.resize(x, (512,) + x.shape[1:]).astype(np.float32)
                 for x in (case.origins, case.directions, case.tmin, case.tmax))
    for config in (dict(algorithm="restart", k=5), dict(algorithm="full", k=0, cull=False)):
        assert_same_bits(*both(bvh, *args, **config))
