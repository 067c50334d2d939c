"""Bounded compiles: the few array shapes a public traversal is compiled for.

jit compiles one program per array shape and static field, so tracing meshes of many distinct
sizes would compile (and keep in memory, as code sections that are never freed) a new
program for every mesh. The public functions of :mod:`trail.api` therefore trace a BVH padded
into a *bucket* (:func:`bucket`) and rays padded to a bucket of ray counts (:func:`rays`):

=====================  ====================================================================
what                   bucket
=====================  ====================================================================
node rows              next power of two (>= 8): padding rows are all-EMPTY
triangle rows          next power of two (>= 8): padding rows have prim = -1
depth (static)         next multiple of 4, but no further than the restart trail's words
                       already hold (``trail_words * (32 // bits)`` levels): R(k) keeps its
                       state size; F's full stack grows a little. Extra levels stay zero
max_leaf (static)      4, 8 or 16 (the builder's default is 4); extra leaf rows are masked
rays                   next ``m * 2**e`` with m in 4...7 (>= 16): at most 25% padding, and
                       padding rays (tmax = -inf) finish at once
=====================  ====================================================================

Padding changes no result bit and no count (:func:`trail.bvh.pad`); the iteration caps of F
and R(k) grow with the padded node count and depth, but no ray reaches a cap (the termination
theorem), so ``stats.exhausted`` stays False. A workload over meshes of S distinct sizes then
compiles a few programs per doubling of the size range and configuration, instead of S (node
and triangle counts fall into their power-of-two buckets independently, so one triangle bucket
meets about two node buckets). The padding is the same
mechanism as the property harness's (:func:`trail.bvh.pad`, :func:`trail.bvh.next_bucket`),
with the public traversal's own width kept.

A bucketed BVH is made once per BVH object and kept with it (a numpy copy into the padded
arrays, then one transfer). Inside the caller's own ``jit`` the arrays are tracers whose shapes
the caller's program fixes: nothing is padded there.
"""

from __future__ import annotations

import jax
import numpy as np

from .bvh import MAX_LEAF, levels_per_word, max_depth, next_bucket, pad, trail_words

RAY_BUCKETS_PER_OCTAVE = 4
DEPTH_STEP = 4
MIN_RAYS = 16


def shape_of(bvh) -> dict:
    """The bucket of ``bvh``: nodes, triangles, depth and max_leaf it is padded to."""
    n = bvh.width
    # depth: up to a multiple of DEPTH_STEP, never into another trail word (R(k)'s state) and
    # not much further (F's full stack holds depth * (N - 1) entries)
    depth = min(-(-bvh.depth // DEPTH_STEP) * DEPTH_STEP, max_depth(n),
                trail_words(n, bvh.depth) * levels_per_word(n))
    return dict(nodes=next_bucket(bvh.num_nodes), triangles=next_bucket(bvh.num_triangles),
                depth=max(depth, bvh.depth), max_leaf=min(MAX_LEAF, next_bucket(bvh.max_leaf, minimum=4)))


def is_traced(*xs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))


def bucket(bvh):
    """``bvh`` padded into its bucket (:func:`shape_of`); the same object if it is one already.
    Made once per BVH object (cached on it). A BVH of tracers is returned as it is."""
    if is_traced(bvh):
        return bvh
    cached = bvh.__dict__.get("_bucketed")
    if cached is not None:
        return cached
    want = shape_of(bvh)
    have = dict(nodes=bvh.num_nodes, triangles=bvh.num_triangles, depth=bvh.depth,
                max_leaf=bvh.max_leaf)
    with jax.ensure_compile_time_eval():  # concrete arrays also when first met in a caller's jit
        out = bvh if want == have else pad(bvh, **want)
    object.__setattr__(bvh, "_bucketed", out)  # frozen dataclass: a cache, not a field
    return out


def ray_count(n: int) -> int:
    """The bucket of a call over n rays."""
    return next_bucket(n, minimum=MIN_RAYS, per_octave=RAY_BUCKETS_PER_OCTAVE)


def pad_rays(origins, directions, tmin, tmax, n: int):
    """Flat numpy rays [R, 3], [R, 3], [R], [R] grown to n rows. A padding ray has origin 0,
    direction +z and the empty interval [0, -inf]: every traversal finishes it at once (no
    step, a miss)."""
    r = origins.shape[0]
    out = []
    for x, fill in ((origins, 0.0), (directions, (0.0, 0.0, 1.0)), (tmin, 0.0), (tmax, -np.inf)):
        y = np.empty((n,) + x.shape[1:], x.dtype)
        y[:r] = x
        y[r:] = fill
        out.append(y)
    return tuple(out)


def rays(o, d, tmin, tmax):
    """Rays of any leading shape ``lead`` (checked arrays: [..., 3], [..., 3], [...], [...]; numpy,
    or tracers inside the caller's jit) as flat arrays of a bucketed ray count, and ``unpad``:
    the function that cuts a result of the flat padded shape back to ``lead``. Traced rays are
    returned as they are."""
    lead = o.shape[:-1]
    if is_traced(o, d, tmin, tmax):
        return (o, d, tmin, tmax), lambda res: res
    r = int(np.prod(lead, dtype=np.int64))
    n = ray_count(r)
    if n == r and lead == (r,):  # already a bucket: nothing to pad or cut
        return tuple(jax.device_put(x) for x in (o, d, tmin, tmax)), lambda res: res
    flat = (np.asarray(o).reshape(r, 3), np.asarray(d).reshape(r, 3),
            np.asarray(tmin).reshape(r), np.asarray(tmax).reshape(r))
    padded = tuple(jax.device_put(x) for x in pad_rays(*flat, n))  # no compile, unlike jnp.asarray

    def unpad(res):
        # on the host: a device-side slice would compile a program for every ray count
        return jax.tree_util.tree_map(
            lambda x: jax.device_put(np.asarray(x)[:r].reshape(lead + x.shape[1:])), res)

    return padded, unpad
