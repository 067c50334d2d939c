"""Brute force: every ray against every triangle, with the traversals' own triangle test and
tie-break. The oracle the closest-hit theorem compares F and R(k) against."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import intersect
from .bvh import BVH

CHUNK = 1024


def _chunks(bvh: BVH):
    p = bvh.tri.shape[0]
    chunks = -(-p // CHUNK)
    pad = chunks * CHUNK - p
    tri = jnp.concatenate([bvh.tri, jnp.zeros((pad, 3, 3), bvh.tri.dtype)]).reshape(chunks, CHUNK, 3, 3)
    prim = jnp.concatenate([bvh.prim, jnp.full((pad,), -1, jnp.int32)]).reshape(chunks, CHUNK)
    return tri, prim


def trace(bvh: BVH, ray: intersect.Ray, *, intersector: str) -> intersect.Best:
    """The closest hit over every triangle row (rows with prim -1 are padding)."""
    def step(best, xs):
        tri_c, prim_c = xs
        t, u, v = intersect.triangles(ray, tri_c, intersector)
        return intersect.merge(best, intersect.closest_of(t, prim_c, u, v, prim_c >= 0)), None

    best, _ = jax.lax.scan(step, intersect.no_hit(bvh.tri.dtype), _chunks(bvh))
    return best


def count(bvh: BVH, ray: intersect.Ray, *, intersector: str) -> jax.Array:
    """The number of triangle rows hit in [tmin, tmax]: what an all-hits traversal must count
    (every row lies in one leaf, and a leaf holding a hit is entered)."""
    def step(n, xs):
        tri_c, prim_c = xs
        t, _, _ = intersect.triangles(ray, tri_c, intersector)
        return n + jnp.sum((prim_c >= 0) & (t < jnp.inf), dtype=jnp.int32), None

    n, _ = jax.lax.scan(step, jnp.asarray(0, jnp.int32), _chunks(bvh))
    return n
