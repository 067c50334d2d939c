"""What every traversal does at a node and at a leaf, plus the per-ray counters.

F and R(k) call exactly these functions, so they can only differ where the algorithm differs:
which children they enter, push, pop or skip.

References. What a traversal visits next is an int32 ``ref``: ``ref >= 0`` is interior node
``ref``; ``ref < 0`` is a leaf, ``~ref = first * 16 + (count - 1)``. The root is ref 0.

Layout. A traversal reads the BVH through :func:`tables`: every node field split per slot (and
per axis), every triangle coordinate split per vertex and axis, each a flat array over the node
(or triangle) rows. A visit gathers one value per slot from each: a scalar per slot for one ray,
an array [lanes] per slot under ``vmap``, where the lanes are then the arrays' only (and minor)
dimension, the one XLA's CPU loops vectorise, and the node's slots and the leaf's triangles are
Python loops (N and max_leaf are static).
"""

from __future__ import annotations

from typing import NamedTuple, Tuple

import jax
import jax.numpy as jnp

from . import intersect, lanes, order
from .bvh import EMPTY, LEAF, MAX_LEAF, NODE, BVH

CLOSEST, ANY, ALL = "closest", "any", "all"
QUERIES = (CLOSEST, ANY, ALL)
ROOT = 0


def leaf_ref(first, count):
    return ~(first * MAX_LEAF + (count - 1))


_LEAF_BITS = MAX_LEAF.bit_length() - 1  # MAX_LEAF = 16: the count's 4 bits


def decode_leaf(ref):
    x = ~ref  # floor division and modulo by 16, as shifts and masks
    return x >> _LEAF_BITS, (x & (MAX_LEAF - 1)) + 1


def child_refs(kind_row, index_row, count_row):
    """The child references of node rows (EMPTY: 0, which is never a child: node rows are > their
    parent's, leaves are < 0)."""
    return jnp.where(kind_row == NODE, index_row,
                     jnp.where(kind_row == LEAF, leaf_ref(index_row, count_row), 0)).astype(jnp.int32)


def _columns(a) -> tuple:
    """An array [M, N, ...] as a tuple over its second axis (and the axes after it) of [M] arrays."""
    if a.ndim == 2:
        return tuple(a[:, s] for s in range(a.shape[1]))
    return tuple(_columns(a[:, s]) for s in range(a.shape[1]))


class Nodes(NamedTuple):
    """A BVH's nodes as the traversals gather them: per slot s, ``lo[s]`` and ``hi[s]`` (a
    :data:`trail.intersect.Vec` of [M] arrays) and ``ref[s]`` [M] (:func:`child_refs`)."""

    lo: tuple
    hi: tuple
    ref: tuple

    def slots(self, node):
        """(lo, hi, ref) of node row ``node``: lists over the slots."""
        return ([tuple(c[node] for c in b) for b in self.lo],
                [tuple(c[node] for c in b) for b in self.hi], [r[node] for r in self.ref])


class CompressedNodes(NamedTuple):
    """The same for :class:`trail.compressed.CompressedBVH`: each slot's quantized planes are
    gathered and decoded (:meth:`CompressedBVH.boxes`'s arithmetic, one decode per plane)."""

    origin: tuple  # Vec of [M]
    exp: tuple  # 3 x [M] int8
    qlo: tuple  # per slot, 3 x [M] uint8
    qhi: tuple
    ref: tuple

    def slots(self, node):
        from .compressed import _pow2
        dt = self.origin[0].dtype
        p = [c[node] for c in self.origin]
        scale = [_pow2(e[node].astype(jnp.int32), dt) for e in self.exp]
        ref = [r[node] for r in self.ref]
        lo, hi = [], []
        for s in range(len(ref)):
            empty = ref[s] == 0
            lo.append(tuple(jnp.where(empty, jnp.inf, p[a] + self.qlo[s][a][node].astype(dt) * scale[a])
                            for a in range(3)))
            hi.append(tuple(jnp.where(empty, -jnp.inf, p[a] + self.qhi[s][a][node].astype(dt) * scale[a])
                            for a in range(3)))
        return lo, hi, ref


class Triangles(NamedTuple):
    """Triangle rows as the leaf test gathers them: ``coords[3 v + a]`` [P + L] (vertex v,
    axis a) and ``prim`` [P + L], with L = max_leaf padding rows at the end (prim -1), so that
    rows first ... first+L-1 of any leaf exist and need no mask to be read."""

    coords: tuple
    prim: jax.Array

    def block(self, first, size: int):
        """(triangles, prims) of rows first ... first+size-1: lists over the rows of three
        :data:`trail.intersect.Vec` and of prim ids."""
        rows = [first + j for j in range(size)]
        tris = [tuple(tuple(self.coords[3 * v + a][r] for a in range(3)) for v in range(3)) for r in rows]
        return tris, [self.prim[r] for r in rows]


class Tables(NamedTuple):
    nodes: object  # Nodes or CompressedNodes
    triangles: Triangles


def tables(bvh) -> Tables:
    """The BVH in the layout the traversals gather from (computed once per traced program,
    outside the traversal loop): per-slot and per-coordinate arrays, each read one value per
    slot (:class:`Nodes` or :class:`CompressedNodes`, and :class:`Triangles`). Every
    configuration of every traversal reads this one layout, whether its width, stack size,
    culling variant and query are static (the public functions) or traced (the property
    harness)."""
    ml = bvh.max_leaf
    pad = lambda a, fill: jnp.concatenate([a, jnp.full((ml,) + a.shape[1:], fill, a.dtype)])  # noqa: E731
    refs = tuple(child_refs(bvh.kind[:, s], bvh.index[:, s], bvh.count[:, s]) for s in range(bvh.width))
    if hasattr(bvh, "qlo"):
        nodes = CompressedNodes(_columns(bvh.origin[:, None])[0], _columns(bvh.exp[:, None])[0],
                                _columns(bvh.qlo), _columns(bvh.qhi), refs)
    else:
        nodes = Nodes(_columns(bvh.lo), _columns(bvh.hi), refs)
    rows = pad(bvh.tri.reshape(-1, 9), 0)
    return Tables(nodes, Triangles(tuple(rows[:, c] for c in range(9)), pad(bvh.prim, -1)))


class NodeVisit(NamedTuple):
    """One node visit; every field but m a list over the node's slots (scalars, or [lanes]
    arrays)."""

    refs: list  # child references
    t_entry: list  # entry distances of the hit slots (NaN for the others)
    hit: list  # bool
    rank: list  # position among hit children, nearest first
    m: jnp.ndarray  # [] number of hit children


def visit_node(tab: Tables, ray: intersect.Ray, node, t_limit) -> NodeVisit:
    lo, hi, refs = tab.nodes.slots(node)
    n = len(refs)
    # each hit slot's entry distance, NaN where the slot is not hit, computed once (it is read by
    # the order, the entered child and every pushed entry: intersect.keep); then each slot's
    # rank, or n if it is not hit, likewise
    bound = lanes.keep(intersect.cull_bound(t_limit, ray.zero), ray.one)
    t_entry = []
    for s in range(n):
        t, h = intersect.slab(ray, lo[s], hi[s], bound)
        t_entry.append(lanes.keep(jnp.where(h & (refs[s] != 0), t, jnp.nan), ray.one))  # != 0: EMPTY
    hit = [t == t for t in t_entry]
    rank, _ = order.ranks(t_entry, hit)
    code = [lanes.keep(jnp.where(h, r, n), ray.one, small=True) for h, r in zip(hit, rank)]
    hit = [c < n for c in code]
    m = lanes.keep(sum(h.astype(jnp.int32) for h in hit), ray.one, small=True)
    return NodeVisit(refs, t_entry, hit, code, m)


def child_at(v: NodeVisit, r):
    """(ref, entry distance) of the child at rank r; a rank that no hit slot holds gives slot
    0's."""
    return order.at_rank(v.rank, v.hit, r, v.refs), order.at_rank(v.rank, v.hit, r, v.t_entry)


class Rooted(NamedTuple):
    """A ray that starts at its own ``root`` node row instead of :data:`ROOT`: the rays of a
    *forest*, many trees in one BVH's arrays, each ray traversing its own tree (the prover runs
    every tree of a batch through one public call this way). The trail, the stack and every
    other rule are unchanged: a restart re-descends from the ray's root."""

    ray: intersect.Ray
    root: jax.Array  # int32 node row

    @property
    def one(self):
        return self.ray.one

    @property
    def dtype(self):
        return self.ray.dtype


def rooted(ray) -> tuple:
    """(the ray, its root node row): :data:`ROOT` for a plain ray, its own for a :class:`Rooted`."""
    if isinstance(ray, Rooted):
        return ray.ray, ray.root
    return ray, jnp.asarray(ROOT, jnp.int32)


def misses_root(tab: Tables, ray):
    """Whether a valid ray enters no child of its root: every traversal then ends at its first
    step (the root visited, nothing pushed, no leaf), with the same result for every such ray
    (no hit, one step, one iteration). The test is the first step's own node visit (the interval
    has not shrunk yet: the limit is tmax for every query)."""
    ray, root = rooted(ray)
    return (ray.tmax >= ray.tmin) & (visit_node(tab, ray, root, ray.tmax).m == 0)


class Query(NamedTuple):
    """What a traversal accumulates: the best hit, and for ALL queries the number of hits."""

    best: intersect.Best
    n_hits: jnp.ndarray


def leaf_candidate(tab: Tables, ray, ref, t_limit, max_leaf: int, intersector: str):
    """The leaf's best candidate and its number of hits in [tmin, t_limit]: the triangle tests,
    one per row of the leaf (rows past its count are masked), folded in row order."""
    first, count = decode_leaf(ref)
    tris, prims = tab.triangles.block(first, max_leaf)
    valid = [j < count for j in range(max_leaf)]
    hits = intersect.triangles(ray, tris, intersector)
    best = intersect.no_hit(ray.dtype, jnp.shape(ray.tmin))
    n = jnp.zeros(jnp.shape(ray.tmin), jnp.int32)
    for (t, u, v), prim, ok in zip(hits, prims, valid):
        t = lanes.keep(t, ray.one)  # read by every field of the fold
        ok = ok & (t <= t_limit) & (t < jnp.inf)
        best = intersect.merge(best, intersect.Best(jnp.where(ok, t, jnp.inf),
                                                    jnp.where(ok, prim, intersect.INT_MAX), u, v))
        n = n + ok.astype(jnp.int32)
    return best, n


LEAF_BATCH = 1 / 8
"""Under vmap, the lanes at a leaf are tested in batches of this share of the lanes
(:func:`trail.lanes.only_where`): one compiled copy of the triangle tests, run as many times as
batches are needed (camera rays: about 1/8 of the lanes are at a leaf at each step)."""


def visit_leaf(tab: Tables, max_leaf: int, ray, ref, q: Query, t_limit, active, intersector: str,
               query: str):
    """Test leaf ``ref``'s triangles when ``active`` (the lane is at a leaf), merging its best
    candidate into ``q``. Returns (q', the leaf's triangle count).

    The triangle tests run through :func:`trail.lanes.only_where`: under vmap only the lanes at
    a leaf pay for them (a step at an interior node does not), one lane at a time it is a cond;
    an inactive lane's answer is never used, so either way the bits are the same."""
    _, count = decode_leaf(ref)
    dt = ray.dtype

    def test(ray, ref, t_limit, tab):
        # stored at the bucket's size, before each lane reads its answer back (intersect.keep)
        best, n = leaf_candidate(tab, ray, ref, t_limit, max_leaf, intersector)
        return intersect.Best(*(lanes.keep(x, ray.one) for x in best)), lanes.keep(n, ray.one)

    def skip(ray, ref, t_limit, tab):
        return intersect.no_hit(dt), jnp.asarray(0, jnp.int32)

    cand, n_valid = lanes.only_where(test, skip, active, ray, ref, t_limit, tab, bucket=LEAF_BATCH)
    best = intersect.merge(q.best, cand)
    best = intersect.Best(*(jnp.where(active, b, o) for b, o in zip(best, q.best)))
    n_hits = q.n_hits + jnp.where(active, n_valid, 0).astype(jnp.int32)
    return Query(best, n_hits), count


def choice(setting, value: str, options):
    """Whether a configuration ``setting`` equals ``value``. A setting is a string (static: a
    Python bool, the other branches are never traced) or a traced int32 index into ``options``
    (the harness: one compiled program serves every option)."""
    if isinstance(setting, str):
        return setting == value
    return setting == options.index(value)


def limit(ray, q: Query, query):
    """The far end of the interval still searched: shrinks with the best hit for CLOSEST only."""
    closest = choice(query, CLOSEST, QUERIES)
    if closest is False:
        return ray.tmax
    shrunk = jnp.minimum(q.best.t, ray.tmax)
    return shrunk if closest is True else jnp.where(closest, shrunk, ray.tmax)


def finished_early(q: Query, query):
    return choice(query, ANY, QUERIES) & (q.best.t < jnp.inf)


class Stats(NamedTuple):
    steps: jnp.ndarray  # node visits: interior nodes plus leaves
    leaves: jnp.ndarray  # leaf visits
    prim_tests: jnp.ndarray  # ray-triangle tests
    restarts: jnp.ndarray  # re-descents from the root (R only)
    max_stack: jnp.ndarray  # deepest stack use (entries)
    iterations: jnp.ndarray  # loop iterations, including pop-only ones
    exhausted: jnp.ndarray  # the iteration cap was reached (never, by the termination theorem)


def zero_stats() -> Stats:
    z = jnp.asarray(0, jnp.int32)
    return Stats(z, z, z, z, z, z, jnp.asarray(False))


def count_visit(s: Stats, is_node, is_leaf, prims, stack_size) -> Stats:
    i32 = jnp.int32
    return s._replace(
        steps=s.steps + (is_node | is_leaf).astype(i32),
        leaves=s.leaves + is_leaf.astype(i32),
        prim_tests=s.prim_tests + jnp.where(is_leaf, prims, 0).astype(i32),
        max_stack=jnp.maximum(s.max_stack, stack_size),
        iterations=s.iterations + 1,
    )


class Record(NamedTuple):
    """The visit record: leaf ids (first triangle row of the leaf) in visit order, the first
    ``capacity`` of them, and how many leaves were visited in all."""

    leaves: jnp.ndarray  # [capacity] int32, -1 past the end
    n: jnp.ndarray  # [] int32


def empty_record(capacity: int) -> Record:
    return Record(jnp.full((capacity,), -1, jnp.int32), jnp.asarray(0, jnp.int32))


def record_leaf(r: Record, is_leaf, ref) -> Record:
    if r.leaves.shape[0] == 0:
        return r._replace(n=r.n + is_leaf.astype(jnp.int32))
    first, _ = decode_leaf(ref)
    at = (jnp.arange(r.leaves.shape[0]) == r.n) & is_leaf
    return Record(jnp.where(at, first, r.leaves), r.n + is_leaf.astype(jnp.int32))
