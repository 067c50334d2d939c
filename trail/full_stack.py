"""The reference traversal F: ordered front-to-back traversal with a stack that never overflows.

At a node, the hit children are sorted by (entry distance, slot); the nearest is entered and the
others are pushed far to near. A leaf tests its triangles. A pop takes the top entry. With
``cull=True`` (F+cull) every entry stores its entry distance and is skipped at pop when that
distance is beyond the best hit found since (with the same conservative bound as the box test).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import intersect, lanes, short_stack, visit
from .bvh import BVH

VISIT, POP, DONE = 0, 1, 2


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


def kernel(bvh: BVH, *, cull, intersector: str, query, record: int, dtype=jnp.float32):
    """F as a one-ray :class:`trail.lanes.Kernel`. ``cull`` is a bool or a traced bool;
    ``query`` a name of visit.QUERIES or a traced index into it (see :func:`trail.visit.choice`);
    ``dtype`` the rays' float dtype."""
    cap_stack = bvh.full_stack_size
    with_dist = cull is not False
    dt = jnp.dtype(dtype)
    st0 = short_stack.empty(cap_stack, cap_stack, with_last=False, with_dist=with_dist, dtype=dt)
    q0 = visit.Query(intersect.no_hit(dt), jnp.asarray(0, jnp.int32))
    cap = iteration_cap(bvh)
    # see trail.restart.kernel: per slot for a static configuration, else the compact rows
    tab = visit.tables(bvh, slots=isinstance(cull, bool) and isinstance(query, str))

    def init(ray):
        valid = ray.tmax >= ray.tmin
        return (jnp.where(valid, VISIT, DONE), jnp.asarray(visit.ROOT, jnp.int32), st0, q0,
                visit.zero_stats(), visit.empty_record(record))

    def running(s):
        return (s[0] != DONE) & (s[4].iterations < cap)

    def body(ray, s):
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
            ref, dist = visit.child_at(v, v.m - 1 - e)
            return ref, jnp.zeros(e.shape, bool), dist

        pushed = short_stack.push_many(st, n_push, entry, cap_stack, most=bvh.width - 1)
        near_ref, _ = visit.child_at(v, jnp.asarray(0, jnp.int32))
        stats = visit.count_visit(stats, is_node, is_leaf, prims, pushed.size)

        top_ref, _, top_dist = short_stack.peek(st)
        lim_after = visit.limit(ray, q, query)
        skip = (cull & (top_dist > intersect.cull_bound(lim_after, ray.zero))) if with_dist else jnp.asarray(False)
        empty = st.size == 0
        mode_pop = jnp.where(empty, DONE, jnp.where(skip, POP, VISIT))
        new_mode = jnp.where(descend, VISIT, mode_pop)
        new_mode = jnp.where(visit.finished_early(q, query), DONE, new_mode)
        new_cur = jnp.where(descend, near_ref, top_ref)
        new_st = select(descend, pushed, select(empty, st, short_stack.drop_top(st, cap_stack)))
        return new_mode, new_cur, new_st, q, stats, rec

    def finish(s):
        mode, _, _, q, stats, rec = s
        return Trace(q, stats._replace(exhausted=mode != DONE), rec)

    return lanes.Kernel(init, body, running, finish, alike=lambda ray: visit.misses_root(tab, ray))
