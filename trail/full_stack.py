"""The reference traversal F: ordered front-to-back traversal with a stack that never overflows.

At a node, the hit children are sorted by (entry distance, slot); the nearest is entered and the
others are pushed far to near. A leaf tests its triangles. A pop takes the top entry. With
``cull=True`` (F+cull) every entry stores its entry distance and is skipped at pop when that
distance is beyond the best hit found since (with the same conservative bound as the box test).
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from . import intersect, lanes, visit
from .bvh import BVH

VISIT, POP, DONE = 0, 1, 2


class Stack(NamedTuple):
    """F's stack: ``size`` entries at the bottom of arrays of :attr:`trail.BVH.full_stack_size`
    (N-1 entries pushed per interior level: it never overflows), the top at ``size - 1``. A
    plain stack, not R(k)'s ring (:mod:`trail.short_stack`): F is the reference, and its stack
    may be hundreds of entries deep, where a ring's per-slot layout would not compile."""

    ref: jnp.ndarray  # [S] int32 references
    dist: Optional[jnp.ndarray]  # [S] entry distances (F+cull), or None
    size: jnp.ndarray  # [] int32


def empty_stack(capacity: int, *, with_dist: bool, dtype) -> Stack:
    return Stack(jnp.zeros((capacity,), jnp.int32),
                 jnp.zeros((capacity,), dtype) if with_dist else None, jnp.asarray(0, jnp.int32))


def push(st: Stack, n_push, entry) -> Stack:
    """Push entries e = 0 ... n_push-1 in that order (entry n_push-1 ends on top); ``entry(e)``
    maps int32 entry numbers [S] to (ref, dist) [S]."""
    pos = jnp.arange(st.ref.shape[0], dtype=jnp.int32)
    e = pos - st.size
    written = (e >= 0) & (e < n_push)
    ref, dist = entry(jnp.maximum(e, 0))
    return Stack(jnp.where(written, ref, st.ref),
                 jnp.where(written, dist, st.dist) if st.dist is not None else None,
                 st.size + n_push)


def peek(st: Stack):
    """(ref, dist) of the top entry (garbage when empty)."""
    at = jnp.arange(st.ref.shape[0], dtype=jnp.int32) == st.size - 1
    ref = jnp.sum(jnp.where(at, st.ref, 0)).astype(jnp.int32)
    dist = jnp.sum(jnp.where(at, st.dist, 0)).astype(st.dist.dtype) if st.dist is not None else None
    return ref, dist


def pop(st: Stack) -> Stack:
    return st._replace(size=jnp.maximum(st.size - 1, 0))


class Trace(NamedTuple):
    query: visit.Query
    stats: visit.Stats
    record: visit.Record


def select(c, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


def iteration_cap(bvh: BVH) -> int:
    """F visits every reference at most once and skips each culled entry at most once."""
    return 2 * bvh.num_nodes * bvh.width + 4


def trace(bvh: BVH, ray: intersect.Ray, **config) -> Trace:
    """Trace one ray to the end; ``config`` as for :func:`kernel`."""
    return lanes.run_one(kernel(bvh, dtype=ray.dtype, **config), ray)


def kernel(bvh: BVH, *, cull, intersector: str, query, record: int, iterations: int | None = None,
           dtype=jnp.float32):
    """F as a one-ray :class:`trail.lanes.Kernel`. ``cull`` is a bool or a traced bool;
    ``query`` a name of visit.QUERIES or a traced index into it (see :func:`trail.visit.choice`);
    ``iterations`` and the rays as for :func:`trail.restart.kernel`; ``dtype`` the rays' float
    dtype."""
    cap_stack = bvh.full_stack_size
    with_dist = cull is not False
    dt = jnp.dtype(dtype)
    st0 = empty_stack(cap_stack, with_dist=with_dist, dtype=dt)
    q0 = visit.Query(intersect.no_hit(dt), jnp.asarray(0, jnp.int32))
    cap = iteration_cap(bvh) if iterations is None else iterations
    tab = visit.tables(bvh)

    def init(ray):
        ray, root = visit.rooted(ray)
        valid = ray.tmax >= ray.tmin
        return (jnp.where(valid, VISIT, DONE), root, st0, q0,
                visit.zero_stats(), visit.empty_record(record))

    def running(s):
        return (s[0] != DONE) & (s[4].iterations < cap)

    def body(ray, s):
        ray, _ = visit.rooted(ray)
        mode, cur, st, q, stats, rec = s
        lim = visit.limit(ray, q, query)
        is_node = (mode == VISIT) & (cur >= 0)
        is_leaf = (mode == VISIT) & (cur < 0)
        v = visit.visit_node(tab, ray, jnp.maximum(cur, 0), lim)
        q, prims = visit.visit_leaf(tab, bvh.max_leaf, ray, cur, q, lim, is_leaf, intersector, query)
        rec = visit.record_leaf(rec, is_leaf, cur)

        descend = is_node & (v.m >= 1)
        n_push = jnp.where(descend, v.m - 1, 0)

        def entry(e):
            return visit.child_at(v, v.m - 1 - e)

        pushed = push(st, n_push, entry)
        near_ref, _ = visit.child_at(v, jnp.asarray(0, jnp.int32))
        stats = visit.count_visit(stats, is_node, is_leaf, prims, pushed.size)

        top_ref, top_dist = peek(st)
        lim_after = visit.limit(ray, q, query)
        skip = (cull & (top_dist > intersect.cull_bound(lim_after, ray.zero))) if with_dist else jnp.asarray(False)
        empty = st.size == 0
        mode_pop = jnp.where(empty, DONE, jnp.where(skip, POP, VISIT))
        new_mode = jnp.where(descend, VISIT, mode_pop)
        new_mode = jnp.where(visit.finished_early(q, query), DONE, new_mode)
        new_cur = jnp.where(descend, near_ref, top_ref)
        new_st = select(descend, pushed, select(empty, st, pop(st)))
        return new_mode, new_cur, new_st, q, stats, rec

    def finish(s):
        mode, _, _, q, stats, rec = s
        return Trace(q, stats._replace(exhausted=mode != DONE), rec)

    return lanes.Kernel(init, body, running, finish, alike=lambda ray: visit.misses_root(tab, ray))
