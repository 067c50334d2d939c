"""The restart-trail traversal R(k): a short stack of k entries plus a restart trail.

Per ray the state is the trail (``bvh.trail_words`` uint32 words), the short stack (k node
references, their last-child bits in one uint32, and for ``cull="distance"`` k entry
distances), the current reference and level, and the best hit.

Descend at a node on ``level`` (counter c = trail[level]): sort the hit children; if c is the
sentinel N-1 and some deeper counter is non-zero, keep only the farthest; otherwise drop the c
nearest (see :mod:`trail.restart_trail` for why the deepest non-zero counter is read as a count).
None left: pop. One left: set the counter to N-1 and enter it. Several: enter the nearest and
push the others far to near, the farthest with its last-child bit.

Pop: find the deepest level above the current one whose counter is not N-1 (none: done),
increment it and clear every deeper counter; take the top entry (last-child bit: set that level
to N-1); with an empty short stack, restart from the root.

Stack culling (``cull``):
- ``"none"``: entries are visited when popped;
- ``"distance"``: each entry stores its entry distance and is skipped at pop once a closer hit
  exists (it counts as finished);
- ``"parent"``: instead of pushing the other children, push the node itself once; a pop
  re-intersects it and the trail's counter says which children are finished. One entry per level,
  no last-child bits, one extra step per re-intersection.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import intersect, lanes, short_stack, visit
from . import restart_trail as rt
from .bvh import BVH
from .full_stack import DONE, POP, VISIT, Trace, select

CULLS = ("none", "distance", "parent")
MAX_STACK = 32


def iteration_cap(bvh: BVH) -> int:
    """Each reference is finished once; between two finishes a restart re-descends at most
    ``depth + 1`` levels, and a culled pop costs one pop-only iteration."""
    return (bvh.num_nodes * bvh.width + 2) * (bvh.depth + 3) * 2


def trace(bvh: BVH, ray: intersect.Ray, **config) -> Trace:
    """Trace one ray to the end (a ``while_loop`` over :func:`kernel`'s step); ``config`` as
    for :func:`kernel`."""
    return lanes.run_one(kernel(bvh, dtype=ray.dtype, **config), ray)


def kernel(bvh: BVH, *, capacity: int, cull: str, intersector: str, query: str, record: int,
           k=None, width=None, words: int | None = None, iterations: int | None = None,
           dtype=jnp.float32) -> lanes.Kernel:
    """R(k) as a one-ray :class:`trail.lanes.Kernel`. ``capacity`` (static) sizes the short
    stack's arrays; ``k`` (default capacity) is its logical size and ``width`` (default
    bvh.width) the trail's N: either may be a traced int32, so that one compiled program serves
    a whole range of them (the harness runs trees of every width padded into a 16-wide
    layout). ``words`` overrides the trail's static word count (default: what bvh.depth needs
    at this width). ``iterations`` overrides the iteration cap (default
    :func:`iteration_cap` of ``bvh``: a forest passes one tree's). ``dtype``: the rays' float
    dtype. The kernel's rays are :class:`trail.intersect.Ray` or, for a forest,
    :class:`trail.visit.Rooted`."""
    k = capacity if k is None else k
    lay = rt.Layout(bvh.width if width is None else width)
    sentinel = lay.sentinel
    words = bvh.trail_words if words is None else words
    dt = jnp.dtype(dtype)
    is_parent = visit.choice(cull, "parent", CULLS)
    is_dist = visit.choice(cull, "distance", CULLS)
    with_dist = is_dist is not False
    st0 = short_stack.empty(capacity, k, with_last=is_parent is not True, with_dist=with_dist, dtype=dt)
    q0 = visit.Query(intersect.no_hit(dt), jnp.asarray(0, jnp.int32))
    zero = jnp.asarray(0, jnp.int32)
    cap = iteration_cap(bvh) if iterations is None else iterations
    tab = visit.tables(bvh)

    def init(ray):
        ray, root = visit.rooted(ray)
        valid = ray.tmax >= ray.tmin
        return (jnp.where(valid, VISIT, DONE), root, zero,
                rt.empty(words), st0, q0, visit.zero_stats(), visit.empty_record(record))

    def running(s):
        return (s[0] != DONE) & (s[6].iterations < cap)

    def body(ray, s):
        ray, root = visit.rooted(ray)
        mode, cur, level, trail, st, q, stats, rec = s
        lim = visit.limit(ray, q, query)
        is_node = (mode == VISIT) & (cur >= 0)
        is_leaf = (mode == VISIT) & (cur < 0)
        v = visit.visit_node(tab, ray, jnp.maximum(cur, 0), lim)
        q, prims = visit.visit_leaf(tab, bvh.max_leaf, ray, cur, q, lim, is_leaf, intersector, query)
        rec = visit.record_leaf(rec, is_leaf, cur)

        # descend
        c = rt.get(trail, lay, level)
        keep_far = (c == sentinel) & ~rt.deeper_zero(trail, lay, level)
        # stored once, read by the entered child, the trail and every stack slot (intersect.keep)
        first = lanes.keep(jnp.where(keep_far, v.m - 1, c), ray.one, small=True)
        left = v.m - first
        descend = is_node & (left >= 1)
        enter_ref, _ = visit.child_at(v, first)
        trail_down = select(left == 1, rt.set(trail, lay, level, sentinel), trail)
        if capacity > 0:
            # cull="parent": push the node itself once; otherwise the other children, far to near
            n_push = jnp.where(is_parent, jnp.where(descend & (left >= 2), 1, 0),
                               jnp.where(descend, left - 1, 0))
            n_push = lanes.keep(n_push, ray.one, small=True)

            def entry(e):
                ref, dist = visit.child_at(v, v.m - 1 - e)
                return (jnp.where(is_parent, cur, ref), (e == 0) & ~jnp.asarray(is_parent),
                        dist if with_dist else None)

            pushed = short_stack.push_many(st, n_push, entry, k, most=bvh.width - 1)
        else:
            pushed = st
        stats = visit.count_visit(stats, is_node, is_leaf, prims, pushed.size)

        # pop
        trail_up, p, found = rt.pop(trail, lay, level - 1)
        p = lanes.keep(p, ray.one, small=True)
        found = p >= 0
        trail_up = tuple(lanes.keep(w, ray.one) for w in trail_up)
        has = (st.size > 0) & found
        top_ref, top_last, top_dist = short_stack.peek(st)
        trail_up = select(has & top_last, rt.set(trail_up, lay, p, sentinel), trail_up)
        if with_dist and capacity > 0:
            skip = is_dist & has & (top_dist > intersect.cull_bound(visit.limit(ray, q, query), ray.zero))
        else:
            skip = jnp.asarray(False)
        restart = found & ~has
        pop_level = jnp.where(is_parent, p, p + 1)  # a parent entry is re-intersected on its level
        pop_mode = jnp.where(~found, DONE, jnp.where(skip, POP, VISIT))
        pop_cur = jnp.where(has, top_ref, root)
        pop_level = jnp.where(has, pop_level, 0)
        popped = select(has, short_stack.drop_top(st, k), st) if capacity > 0 else st

        new_mode = jnp.where(descend, VISIT, pop_mode)
        new_mode = jnp.where(visit.finished_early(q, query), DONE, new_mode)
        new = (new_mode,
               jnp.where(descend, enter_ref, pop_cur),
               jnp.where(descend, level + 1, pop_level),
               select(descend, trail_down, trail_up),
               select(descend, pushed, popped))
        stats = stats._replace(restarts=stats.restarts + (~descend & restart).astype(jnp.int32))
        return (*new, q, stats, rec)

    def finish(s):
        mode, *_, q, stats, rec = s
        return Trace(q, stats._replace(exhausted=mode != DONE), rec)

    return lanes.Kernel(init, body, running, finish, alike=lambda ray: visit.misses_root(tab, ray))
