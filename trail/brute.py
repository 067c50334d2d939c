"""Brute force: every ray against every triangle, with the traversals' own triangle test and
tie-break. The oracle the closest-hit theorem compares F and R(k) against."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import intersect
from .bvh import BVH

CHUNK = 1024


def trace(bvh: BVH, ray: intersect.Ray, *, intersector: str) -> intersect.Best:
    p = bvh.tri.shape[0]
    chunks = -(-p // CHUNK)
    pad = chunks * CHUNK - p
    tri = jnp.concatenate([bvh.tri, jnp.zeros((pad, 3, 3), bvh.tri.dtype)]).reshape(chunks, CHUNK, 3, 3)
    prim = jnp.concatenate([bvh.prim, jnp.full((pad,), -1, jnp.int32)]).reshape(chunks, CHUNK)

    def step(best, xs):
        tri_c, prim_c = xs
        t, u, v = intersect.triangles(ray, tri_c, intersector)
        return intersect.merge(best, intersect.closest_of(t, prim_c, u, v, prim_c >= 0)), None

    best, _ = jax.lax.scan(step, intersect.no_hit(bvh.tri.dtype), (tri, prim))
    return best
