"""Bounded-exhaustive equivalence: every small configuration of one ray and one tree, not a sample.

What R(k) and F do with one ray depends only on a finite amount of data, so for small trees the
harness can check all of it. This module enumerates that data within stated bounds, realises
each configuration exactly in float32, runs it through the real kernels (R(k) for every k, every
culling variant and query kind, F, F+cull, brute force) and checks the theorems on the results.
``trail prove`` is its command.

Configurations
--------------
A *shape* is a tree of width N (every node has N slots) whose slots are

* EMPTY (the validator's +inf/-inf box),
* MISS: a used slot whose box the ray misses,
* LEAF(c): a leaf of c = 1 ... T triangles whose box the ray hits,
* NODE: an interior node whose box the ray hits,

with depth (levels of interior nodes) at most D and at most L leaf slots (LEAF or MISS). A
*configuration* is a shape plus

* an entry distance e(s) for every hit slot s, from the values 0 ... V-1, with e(child) >=
  e(parent) (a child's box lies inside its parent's, so the ray cannot enter it earlier: this
  holds for every valid BVH, it is not a restriction);
* for every triangle of a hit leaf s, either "missed" or a hit distance h >= e(s) (a hit inside
  a box is never before the box's entry; the kernels' triangle test clamps t to make sure);
* the primitive ids: in depth-first (pre-)order of the leaves, or reversed;
* the stack size k, every k from 0 to D + 1, and every culling variant and query kind (these are
  checked together: a configuration counts once, with all of them).

Ties are part of the configuration: equal entry distances are ordered by slot, equal hit
distances by primitive id, exactly as the kernels order them.

Realisation (exact in float32)
------------------------------
The ray starts at o = (0, 0.5, 0.5) with direction (1, 0, 0), interval [0, inf). So the
reciprocal direction is (1, +inf, +inf) and every slab distance along x is exact:
(lo.x - 0) * 1 = lo.x.

* a hit slot with entry e: box (e, 0, 0) ... (V + 1, 4, 2). Along y and z the ray (0.5, 0.5) is
  strictly inside ((0 - 0.5) * inf = -inf, (4 - 0.5) * inf = +inf, never NaN), so the entry is
  max(e, -inf, -inf, tmin) = e exactly and the exit V + 1 (inflated) is beyond every value;
* a MISS slot: the box (V, 3, 0) ... (V, 4, 1) of one triangle (V, 3, 0), (V, 4, 0), (V, 3, 1);
  the ray's y = 0.5 lies outside [3, 4], so (3 - 0.5) * inf = +inf > every exit: never hit;
* a triangle hit at h: (h, 0, 0), (h, 2, 0), (h, 0, 2). Its plane is x = h and the ray passes
  through its interior (y = z = 0.5, strictly inside y, z >= 0, y + z <= 2), so the watertight
  test hits it with t = dot(Ng, v0 - o) / dot(Ng, d) = 4h / 4 = h exactly (and its box entry is
  h, so the clamp leaves it); h = 0 is a hit at the origin (t = +0);
* a missed triangle of a hit leaf: the MISS triangle above (off the ray in y).

Every coordinate is a small integer, exact in float32, and every box contains everything below
it (a hit box's children have entries >= e and lie in y in [0, 4], z in [0, 2], x <= V + 1), so
the validator accepts the tree; the boxes are also what :func:`trail.topology.from_topology`
builds from the topology, the triangles and the per-slot slack that :func:`case_of` computes,
which is how a counterexample is written as a repro file (``tests/test_exhaustive.py`` checks
the two agree array for array, and that the kernels see exactly the intended entries, hits and
t).

Why realising cannot change the behaviour. The kernels read a configuration only through
comparisons of these numbers: ``t_entry <= t_far`` (always true for a hit slot: e <= V - 1 < V
+ 1; always false for EMPTY and MISS), ``t_entry <= cull_bound(best)`` (for integers 0 <= e, h
< 2^20, e <= h (1 + 2 gamma(3)) iff e <= h: the slack is below one), the order of entries (by
value, then slot), a triangle's t against the interval (t <= limit, t >= 0) and the hit order
(by t, then primitive id). With every number exact, each comparison decides as it does on the
configuration's integers, so the traversal takes the path the configuration prescribes; the
answers are t = h and the primitive of the configuration (checked for every configuration
against the configuration's own minimum, see ``realised``).

Symmetry reduction (what is skipped, and why that is sound)
-----------------------------------------------------------
1. Distance values up to order: only assignments whose used values are exactly {0, ..., m - 1}
   for some m <= V are enumerated. Every comparison above is invariant under an order-
   preserving relabelling of the values (including against t = 0 = tmin, since 0 is kept as the
   least value: a relabelling that maps the least value to 0 changes no comparison with tmin
   or with the exact cull bound at 0), so an assignment with gaps behaves exactly as its
   gap-free image, its t relabelled.
2. Within a leaf the triangles' hit distances are enumerated as a non-decreasing sequence,
   missed triangles last. A leaf is tested as a set (``visit_leaf``: every triangle against the
   same limit, the lexicographic minimum of (t, prim), the number of hits), and the leaf's
   primitive ids form a contiguous block in both id orders, so permuting its triangles only
   renames which of its own ids is reported; the path, the hit counts and the order against
   every other leaf's ids are unchanged.
3. A MISS slot holds one triangle: a slot the ray misses is never entered, pushed or tested
   below its box, so what it holds is invisible to the traversals (a miss is a miss at every
   level below, since its box contains everything there).
4. The reversed primitive order is enumerated only when two different leaves hold hits at the
   same distance: primitive ids decide nothing but ties in t (the path depends on t alone:
   culling compares distances, ``finished_early`` asks for any hit), so without a cross-leaf tie
   the two orders differ only in the names of the reported primitives.

Nothing else is skipped: every slot position of every kind, every width in the bounds, every
entry order with its ties, every k, culling variant and query kind.

Theorems checked per configuration (see :func:`check`)
------------------------------------------------------
- ``closest_hit``: brute force returns the configuration's own answer (realisation), and F,
  F+cull and R(k) for every k and culling variant return brute force's (t, prim, u, v), bit for
  bit.
- ``visit_sets`` (closest-hit queries): R(k) tests no leaf twice; leaves(F+cull) ⊆ leaves(R(k))
  ⊆ leaves(F) and R(k)'s leaf order is a subsequence of F's, for every culling variant.
- ``fixed_interval`` (any-hit and all-hits queries, nothing shrinks the interval): R(k) visits
  exactly F's leaves in F's order (F+cull too), returns the same hit, counts the same hits, and
  F's all-hits count is brute force's number of triangles hit (each crossing counted once).
- ``no_restart`` (k >= F's deepest stack use): R(k) never restarts and matches F step for step,
  leaf for leaf (cull "distance": F+cull), for every query kind.
- ``termination``: no traversal reaches its iteration cap, R(k) holds at most k entries (never
  more than F for cull "none"), restarts <= steps(F) and steps(R) <= steps(F) + restarts *
  depth (+ steps(F) for the parent variant, which re-intersects parents), and R(k) visits no
  more leaves than every leaf of the tree once per descent.

These are the clauses of :mod:`properties.theorems` (the optional fields' ones shared through
:mod:`properties.reported`). For an implementation (``trail prove --impl``) only the variants
it declares run and are judged, and a clause that reads an optional field is judged where the
traversals it compares report it (:data:`properties.reported.WHEN_MISSING`).

The iteration caps are those of the kernels on the bucket's padded tree (a few hundred
iterations), so a restart that loops shows up as ``exhausted`` within the batch, with its
configuration, instead of running on.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from typing import NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from properties import reported as P
from properties.reported import Runs
from trail import full_stack, intersect, restart
from trail.visit import ALL
from trail.bvh import BVH, LEAF as K_LEAF, NODE as K_NODE, MAX_WIDTH, MIN_WIDTH

# ------------------------------------------------------------------------------------ bounds


@dataclasses.dataclass(frozen=True)
class Bounds:
    """What is enumerated: widths ``min_width`` ... ``max_width``, depth (levels of interior
    nodes) <= ``max_depth``, <= ``max_leaves`` leaf slots (hit or missed), 1 ... ``max_triangles``
    triangles per hit leaf, <= ``values`` distinct distance values, primitive ids in pre-order
    and (``prim_orders=2``) reversed. k runs over 0 ... max_depth + 1 for every configuration."""

    name: str = "custom"
    min_width: int = 2
    max_width: int = 3
    max_depth: int = 2
    max_leaves: int = 3
    max_triangles: int = 1
    values: int = 3
    prim_orders: int = 2

    def __post_init__(self):
        def need(cond, msg):
            if not cond:
                raise ValueError(msg)
        need(MIN_WIDTH <= self.min_width, f"min_width={self.min_width} is below {MIN_WIDTH}")
        need(self.max_width <= MAX_WIDTH, f"max_width={self.max_width} is above {MAX_WIDTH}")
        need(self.min_width <= self.max_width,
             f"min_width={self.min_width} is larger than max_width={self.max_width}")
        need(1 <= self.max_depth <= 6, f"max_depth={self.max_depth} is outside 1...6")
        need(1 <= self.max_leaves <= 12, f"max_leaves={self.max_leaves} is outside 1...12")
        need(1 <= self.max_triangles <= 4, f"max_triangles={self.max_triangles} is outside 1...4")
        need(1 <= self.values <= 8, f"values={self.values} is outside 1...8")
        need(self.prim_orders in (1, 2), f"prim_orders={self.prim_orders} must be 1 or 2")

    @property
    def ks(self) -> tuple:
        return tuple(range(self.max_depth + 2))

    def describe(self) -> str:
        w = (f"N = {self.min_width}" if self.min_width == self.max_width
             else f"N = {self.min_width}...{self.max_width}")
        return (f"{w}, depth <= {self.max_depth}, <= {self.max_leaves} leaves, <= "
                f"{self.max_triangles} triangles per leaf, <= {self.values} distance values, "
                f"prim ids {'pre-order and reversed' if self.prim_orders == 2 else 'pre-order'}, "
                f"k = 0...{self.max_depth + 1}")


BOUNDS = {
    # the tests: 84,859 configurations; already enough for every planted fault of tests/mutants.py
    "tiny": Bounds("tiny", 2, 3, 2, 3, 1, 2, 2),
    # trail prove's default: 1,346,653 configurations, leaves of up to two triangles (a fault in
    # the leaf fold shows only where a row past a leaf's count exists)
    "ci": Bounds("ci", 2, 3, 2, 3, 2, 2, 2),
    # one triangle per leaf, three distance values (every order of three children's entries):
    # 501,374 configurations
    "values3": Bounds("values3", 2, 3, 2, 3, 1, 3, 2),
    # the documented long run: 100,178,767 configurations
    "large": Bounds("large", 2, 4, 2, 3, 2, 3, 2),
}


# ------------------------------------------------------------------------------------ shapes
#
# A shape is a tuple of slots (the root): None (EMPTY), MISS, an int c (a hit leaf of c
# triangles) or a tuple (a hit interior node). Node rows, leaves and triangle rows are numbered in
# depth-first pre-order, as trail.topology.from_topology numbers them.

MISS = "miss"


def _leaf_slots(slot) -> int:
    if slot is None:
        return 0
    if slot == MISS or isinstance(slot, int):
        return 1
    return sum(_leaf_slots(s) for s in slot)


@functools.lru_cache(maxsize=None)
def _nodes(width: int, depth: int, leaves: int, tris: int) -> tuple:
    """Every node of ``width`` slots, <= ``depth`` levels, 1 ... ``leaves`` leaf slots, hit
    leaves of 1 ... ``tris`` triangles: ((node, leaf slots used), ...)."""
    opts = [(None, 0), (MISS, 1)] + [(c, 1) for c in range(1, tris + 1)]

    def slots(i, budget):
        if i == width:
            yield ()
            return
        choices = list(opts)
        if depth > 1 and budget >= 1:
            choices += list(_nodes(width, depth - 1, budget, tris))
        for s, used in choices:
            if used <= budget:
                for rest in slots(i + 1, budget - used):
                    yield (s,) + rest

    out = []
    for sl in slots(0, leaves):
        used = sum(_leaf_slots(s) for s in sl)
        if used >= 1:
            out.append((sl, used))
    return tuple(out)


class ShapeKey(NamedTuple):
    """The size of a shape, compared lexicographically: smaller shapes are enumerated first."""

    leaves: int  # leaf slots (hit and missed)
    triangles: int  # triangles in hit leaves
    nodes: int  # interior nodes
    width: int
    depth: int


def _stats(shape):
    nodes, tris, depth = 0, 0, 0
    stack = [(shape, 1)]
    while stack:
        node, level = stack.pop()
        nodes += 1
        depth = max(depth, level)
        for s in node:
            if isinstance(s, tuple):
                stack.append((s, level + 1))
            elif isinstance(s, int):
                tris += s
    return nodes, tris, depth


def shape_key(shape) -> ShapeKey:
    nodes, tris, depth = _stats(shape)
    return ShapeKey(_leaf_slots(shape), tris, nodes, len(shape), depth)


def shapes(bounds: Bounds) -> list:
    """Every shape within ``bounds``, smallest first (by :class:`ShapeKey`, then a fixed order)."""
    out = []
    for w in range(bounds.min_width, bounds.max_width + 1):
        for node, _ in _nodes(w, bounds.max_depth, bounds.max_leaves, bounds.max_triangles):
            out.append((shape_key(node), node))
    out.sort(key=lambda x: x[0])
    return [s for _, s in out]


class Layout(NamedTuple):
    """A shape numbered as trail.topology numbers it."""

    shape: tuple
    width: int
    depth: int
    nodes: int  # interior node rows
    rows: int  # triangle rows (hit leaves' triangles, one per MISS slot)
    slots: tuple  # every used slot in pre-order: (node row, slot, kind, child row or first row, count)
    hit: tuple  # hit slots in pre-order: (node row, slot, parent hit index or -1)
    leaves: tuple  # hit leaves: (hit index, first triangle row, count)
    misses: tuple  # MISS slots: (node row, slot, triangle row)
    skeleton: tuple  # what the geometry enumeration depends on: (parents, leaf (hit, count)s)


@functools.lru_cache(maxsize=1 << 16)
def layout(shape) -> Layout:
    slots, hit, leaves, misses = [], [], [], []
    state = {"rows": 1, "tri": 0, "depth": 1}

    def walk(node, row, parent_hit, level):
        state["depth"] = max(state["depth"], level)
        for s, slot in enumerate(node):
            if slot is None:
                continue
            if slot == MISS:
                misses.append((row, s, state["tri"]))
                slots.append((row, s, K_LEAF, state["tri"], 1))
                state["tri"] += 1
            elif isinstance(slot, int):
                hit.append((row, s, parent_hit))
                leaves.append((len(hit) - 1, state["tri"], slot))
                slots.append((row, s, K_LEAF, state["tri"], slot))
                state["tri"] += slot
            else:
                child = state["rows"]
                state["rows"] += 1
                hit.append((row, s, parent_hit))
                slots.append((row, s, K_NODE, child, 0))
                walk(slot, child, len(hit) - 1, level + 1)

    walk(shape, 0, -1, 1)
    skeleton = (tuple(p for _, _, p in hit), tuple((h, c) for h, _, c in leaves))
    return Layout(shape, len(shape), state["depth"], state["rows"], state["tri"], tuple(slots),
                  tuple(hit), tuple(leaves), tuple(misses), skeleton)


# ------------------------------------------------------------------------------------ geometry


class Geometry(NamedTuple):
    """All configurations of one skeleton: entry values [n, H] of the hit slots, triangle
    values [n, T] of the hit leaves' triangles in row order (``values`` = missed), primitive
    order [n] (0: pre-order, 1: reversed) and the number of distinct values used [n]."""

    entries: np.ndarray
    hits: np.ndarray
    order: np.ndarray
    used: np.ndarray


def _expand(arr, lower_col, upper):
    lo = np.zeros(len(arr), np.int16) if lower_col < 0 else arr[:, lower_col].astype(np.int16)
    vals = np.arange(upper + 1, dtype=np.int16)
    r, c = np.nonzero(vals[None, :] >= lo[:, None])
    return np.concatenate([arr[r], vals[c, None].astype(arr.dtype)], axis=1)


@functools.lru_cache(maxsize=1 << 14)
def geometries(skeleton, values: int, prim_orders: int) -> Geometry:
    """Every configuration of a skeleton's distances (module docstring: the constraints, and
    symmetry reductions 1, 2 and 4)."""
    parents, leaves = skeleton
    h = len(parents)
    cols = [(p, values - 1) for p in parents]  # (column of the lower bound, largest value)
    leaf_cols = []
    for hit, count in leaves:
        own = []
        for j in range(count):
            own.append(len(cols))
            cols.append((hit if j == 0 else len(cols) - 1, values))  # non-decreasing, miss last
        leaf_cols.append(own)
    arr = np.zeros((1, 0), np.int8)
    for lower, upper in cols:
        arr = _expand(arr, lower, upper)
    mask = np.zeros(len(arr), np.int64)
    for j in range(arr.shape[1]):
        v = arr[:, j].astype(np.int64)
        mask |= np.where(v < values, np.int64(1) << v, 0)
    gapless = (mask & (mask + 1)) == 0
    arr, mask = arr[gapless], mask[gapless]
    used = np.zeros(len(arr), np.int8)
    for b in range(values):
        used += ((mask >> b) & 1).astype(np.int8)
    entries, hits = arr[:, :h], arr[:, h:]
    order = np.zeros(len(arr), np.int8)
    if prim_orders == 2 and len(leaves) >= 2:
        seen = np.zeros(len(arr), np.int64)
        dup = np.zeros(len(arr), np.int64)
        for own in leaf_cols:
            lm = np.zeros(len(arr), np.int64)
            for j in own:
                v = arr[:, j].astype(np.int64)
                lm |= np.where(v < values, np.int64(1) << v, 0)
            dup |= seen & lm
            seen |= lm
        tie = dup != 0
        entries = np.concatenate([entries, entries[tie]])
        hits = np.concatenate([hits, hits[tie]])
        used = np.concatenate([used, used[tie]])
        order = np.concatenate([order, np.ones(int(tie.sum()), np.int8)])
    return Geometry(entries, hits, order, used)


def count(bounds: Bounds) -> int:
    """How many configurations ``bounds`` holds (without running anything)."""
    return sum(len(geometries(layout(s).skeleton, bounds.values, bounds.prim_orders).order)
               for s in shapes(bounds))


# ------------------------------------------------------------------------------------ realisation

ORIGIN = np.array([0.0, 0.5, 0.5], np.float32)
DIRECTION = np.array([1.0, 0.0, 0.0], np.float32)


def _hit_triangle(h):
    h = np.asarray(h, np.float32)[..., None, None]
    base = np.array([[0, 0, 0], [0, 2, 0], [0, 0, 2]], np.float32)
    return np.where(np.arange(3) == 0, h, base)  # x = h, y and z from base


def _miss_triangle(values):
    return np.array([[values, 3, 0], [values, 4, 0], [values, 3, 1]], np.float32)


class Bucket(NamedTuple):
    """The padded array sizes of one compiled program: slots, node rows, triangle rows, depth
    and triangles per leaf (static), and the leaf-record capacity."""

    width: int
    nodes: int
    rows: int
    depth: int
    max_leaf: int
    record: int


def bucket_of(bounds: Bounds, width: Optional[int] = None) -> Bucket:
    """The bucket that holds every shape of ``bounds`` (``width``: every shape of that width,
    in arrays exactly that wide, which :func:`prove` uses: one compiled program per width, the
    trail's N a constant in it, as in trail's own traversals)."""
    ls = [layout(s) for s in shapes(bounds) if width is None or len(s) == width]
    if not ls:
        raise ValueError(f"width={width} is outside the bounds' widths "
                         f"{bounds.min_width}...{bounds.max_width}")
    return Bucket(bounds.max_width if width is None else int(width), max(l.nodes for l in ls),
                  max(l.rows for l in ls), bounds.max_depth, bounds.max_triangles,
                  2 * bounds.max_leaves + 2)


class Batch(NamedTuple):
    """Realised configurations, stacked: the BVH arrays in the bucket's layout (numpy), the
    trees' true widths and depths, and what each configuration must answer."""

    lo: np.ndarray  # [B, M, W, 3] float32
    hi: np.ndarray
    kind: np.ndarray  # [B, M, W] int8
    index: np.ndarray  # [B, M, W] int32
    count: np.ndarray
    tri: np.ndarray  # [B, P, 3, 3] float32
    prim: np.ndarray  # [B, P] int32
    width: np.ndarray  # [B] int32
    depth: np.ndarray  # [B] int32
    expect_t: np.ndarray  # [B] float32 (inf: no hit)
    expect_prim: np.ndarray  # [B] int32 (-1: no hit)


def realise(shape, geo: Geometry, values: int, bucket: Bucket) -> Batch:
    """The BVH arrays of every configuration ``geo`` of ``shape`` (module docstring:
    Realisation), padded to ``bucket``."""
    lay = layout(shape)
    n, (m, w, p) = len(geo.order), (bucket.nodes, bucket.width, bucket.rows)
    lo = np.full((m, w, 3), np.inf, np.float32)
    hi = np.full((m, w, 3), -np.inf, np.float32)
    kind = np.zeros((m, w), np.int8)
    index = np.zeros((m, w), np.int32)
    count = np.zeros((m, w), np.int32)
    tri = np.zeros((p, 3, 3), np.float32)
    for row, s, k, idx, c in lay.slots:
        kind[row, s], index[row, s], count[row, s] = k, idx, c
        lo[row, s], hi[row, s] = (0, 0, 0), (values + 1, 4, 2)
    miss_tri = _miss_triangle(values)
    for row, s, r in lay.misses:
        lo[row, s], hi[row, s] = miss_tri.min(0), miss_tri.max(0)
        tri[r] = miss_tri
    lo = np.broadcast_to(lo, (n, m, w, 3)).copy()
    if lay.hit:
        hr = np.array([r for r, _, _ in lay.hit])
        hs = np.array([s for _, s, _ in lay.hit])
        lo[:, hr, hs, 0] = geo.entries
    tri = np.broadcast_to(tri, (n, p, 3, 3)).copy()
    rows = np.array([first + j for _, first, c in lay.leaves for j in range(c)], np.int64)
    prim_pre = np.arange(p, dtype=np.int32)
    prim_rev = (lay.rows - 1 - prim_pre).astype(np.int32)
    prim_pre = np.where(prim_pre < lay.rows, prim_pre, -1)
    prim_rev = np.where(prim_pre >= 0, prim_rev, -1)
    prim = np.where(geo.order[:, None] == 1, prim_rev, prim_pre).astype(np.int32)
    expect_t = np.full(n, np.inf, np.float32)
    expect_prim = np.full(n, -1, np.int32)
    if len(rows):
        hv = geo.hits.astype(np.int32)
        missed = hv >= values
        tri[:, rows] = np.where(missed[..., None, None], miss_tri, _hit_triangle(np.minimum(hv, values)))
        key = np.where(missed, np.iinfo(np.int32).max, hv * 64 + prim[:, rows])  # (t, prim)
        best = key.min(axis=1)
        some = best < np.iinfo(np.int32).max
        expect_t = np.where(some, best // 64, np.inf).astype(np.float32)
        expect_prim = np.where(some, best % 64, -1).astype(np.int32)
    return Batch(lo, np.broadcast_to(hi, (n, m, w, 3)), np.broadcast_to(kind, (n, m, w)),
                 np.broadcast_to(index, (n, m, w)), np.broadcast_to(count, (n, m, w)), tri, prim,
                 np.full(n, lay.width, np.int32), np.full(n, lay.depth, np.int32), expect_t,
                 expect_prim)


def concat(batches: Sequence[Batch]) -> Batch:
    return Batch(*(np.concatenate([getattr(b, f) for b in batches]) for f in Batch._fields))


def take(batch: Batch, idx) -> Batch:
    return Batch(*(np.asarray(x)[idx] for x in batch))


def case_of(shape, entries, hits, order, k: int, values: int):
    """One configuration as a :class:`properties.strategies.Case` (a topology, triangles by
    primitive id and per-slot slack; the BVH rebuilt by trail.topology.from_topology), the form
    a repro file stores. Its arrays equal :func:`realise`'s before padding."""
    from properties.strategies import Case
    from trail.topology import from_topology

    lay = layout(shape)
    entries = [int(x) for x in entries]
    hits = [int(x) for x in hits]
    prim_of = (lambda r: r) if order == 0 else (lambda r: lay.rows - 1 - r)
    tris = np.zeros((lay.rows, 3, 3), np.float32)
    miss_tri = _miss_triangle(values)
    vals = iter(hits)
    rowval = {}
    for _, first, c in lay.leaves:
        for j in range(c):
            rowval[first + j] = next(vals)
    for r in range(lay.rows):
        v = rowval.get(r, values)
        tris[prim_of(r)] = miss_tri if v >= values else _hit_triangle(v)
    hit_at = {(r, s): i for i, (r, s, _) in enumerate(lay.hit)}
    state = {"row": 0, "tri": 0}
    slack = []  # per used slot in pre-order: (designed lo - what from_topology unions, hi - ...)

    def designed(row, s, slot):
        if slot == MISS:
            return miss_tri.min(0).astype(np.float64), miss_tri.max(0).astype(np.float64)
        return (np.array([entries[hit_at[(row, s)]], 0, 0], np.float64),
                np.array([values + 1, 4, 2], np.float64))

    def build(node, row):
        out = []
        for s, slot in enumerate(node):
            if slot is None:
                out.append(None)
                continue
            want_lo, want_hi = designed(row, s, slot)
            i = len(slack)
            slack.append(None)
            if slot == MISS or isinstance(slot, int):
                c = 1 if slot == MISS else slot
                ids = tuple(prim_of(state["tri"] + j) for j in range(c))
                state["tri"] += c
                v = tris[list(ids)].reshape(-1, 3).astype(np.float64)
                out.append(ids)
                slack[i] = (v.min(0) - want_lo, want_hi - v.max(0))
            else:
                state["row"] += 1
                child_row = state["row"]
                out.append(build(slot, child_row))
                boxes = [designed(child_row, cs, c) for cs, c in enumerate(slot) if c is not None]
                u_lo = np.min([b[0] for b in boxes], 0)
                u_hi = np.max([b[1] for b in boxes], 0)
                slack[i] = (u_lo - want_lo, want_hi - u_hi)
        return out

    tree = build(shape, 0)
    slack_arr = np.array([[lo_, hi_] for lo_, hi_ in slack], np.float64)
    bvh = from_topology(tree, tris, width=lay.width, slack=slack_arr)
    return Case(width=lay.width, k=int(k), tree=tree, triangles=tris, slack=slack_arr,
                shape=f"exhaustive {describe_shape(shape)}", geometry="exhaustive",
                origins=ORIGIN[None].copy(), directions=DIRECTION[None].copy(),
                tmin=np.zeros(1, np.float32), tmax=np.full(1, np.inf, np.float32),
                ray_kinds=("exhaustive",), bvh=bvh)


def describe_shape(shape) -> str:
    def one(slot):
        if slot is None:
            return "-"
        if slot == MISS:
            return "miss"
        if isinstance(slot, int):
            return f"leaf{slot}"
        return "[" + " ".join(one(s) for s in slot) + "]"
    return one(shape)


# ------------------------------------------------------------------------------------ traversal

CULLS = ("none", "distance", "parent")  # trail.restart.CULLS
QUERIES = ("closest", "any", "all")  # trail.visit.QUERIES


class Results(NamedTuple):
    """What the checks read: brute force [B] (t, prim, u, v only; the rest unreported), F [B, 2, 3]
    (cull none/distance x query closest/any/all) and R [B, len(ks), 3, 3] (k x cull
    none/distance/parent x query)."""

    brute: Runs
    full: Runs
    restart: Runs


class KernelTraversal:
    """trail's own traversals as the public functions run them: every configuration of a batch
    is one tree of a *forest* (the batch's trees side by side in one BVH's arrays, each ray
    starting at its own tree's root, :class:`trail.visit.Rooted`), traced by
    :func:`trail.api._trace` (the program behind ``closest_hit``, ``any_hit`` and ``all_hits``:
    buckets and padding, ``lanes`` persistent lanes with refills, the root-miss shortcut, leaf
    lanes in batches and the exact edge functions' cond) with every setting static: one program
    per (width, k, cull, query) for R(k), capacity k (0 for R(0)), and per (cull, query) for F.
    Brute force is the oracle's own program (every triangle of the tree, vmapped over the
    trees). ``chunk`` configurations run per call (the last call is padded with copies of the
    first), ``lanes`` of them in flight.

    Any object with ``__call__(batch, bucket, ks) -> Results`` can take its place in
    :func:`prove` (another implementation of the traversals)."""

    def __init__(self, chunk: int = 4096, label: Optional[str] = None, lanes: int = 1024,
                 culls: Sequence[str] = None, queries: Sequence[str] = None):
        if int(chunk) < 1:
            raise ValueError(f"chunk={chunk} must be >= 1 (configurations per compiled call)")
        if int(lanes) < 1:
            raise ValueError(f"lanes={lanes} must be >= 1")
        culls = CULLS if culls is None else tuple(culls)
        queries = QUERIES if queries is None else tuple(queries)
        if "none" not in culls or "closest" not in queries or not set(culls) <= set(CULLS) \
                or not set(queries) <= set(QUERIES):
            raise ValueError(f"culls={culls}, queries={queries}: subsets of {CULLS} and {QUERIES} "
                             "holding 'none' and 'closest'")
        self.chunk = int(chunk)
        self.lanes = int(lanes)
        self.label = label
        self.declared = PUBLIC & np.array([[c in culls and q in queries for q in QUERIES] for c in CULLS])

    def __call__(self, batch: Batch, bucket: Bucket, ks: Sequence[int]) -> Results:
        from properties import harness

        label = harness._VARIANT[0] if self.label is None else self.label
        n = len(batch.width)
        if not (np.asarray(batch.width) == bucket.width).all():
            raise ValueError("every tree of a batch must be as wide as its bucket "
                             "(prove() groups the shapes by width)")
        out = []
        for start in range(0, n, self.chunk):
            idx = np.arange(start, min(n, start + self.chunk))
            part = take(batch, np.concatenate([idx, np.zeros(self.chunk - len(idx), np.int64)]))
            out.append(_trace_forest(part, bucket, tuple(ks), len(idx), self.lanes, label,
                                     self.declared))
        return Results(*(Runs(*(np.concatenate([getattr(getattr(o, r), f) for o in out])
                                for f in Runs._fields)) for r in Results._fields))


PUBLIC = np.array([[True, True, True], [True, False, False], [True, False, False]])
"""[cull, query] (restart.CULLS x visit.QUERIES): the R(k) variants a public function runs
(``closest_hit(cull=...)``, ``any_hit``, ``all_hits``); for F, rows none and distance (F+cull:
``closest_hit_full_stack(cull=True)``) of the same."""


def forest(batch: Batch, bucket: Bucket):
    """The batch's trees as one BVH (tree b's node rows at b M ..., its triangle rows at b P ...,
    its child references offset to match), each tree's root row, and each tree's first
    triangle row (what its leaf ids are offset by)."""
    from trail.bvh import BVH as _BVH

    b, m, w = batch.kind.shape
    p = batch.tri.shape[1]
    tree = np.arange(b, dtype=np.int64)[:, None, None]
    index = np.where(batch.kind == K_NODE, batch.index + tree * m,
                     np.where(batch.kind == K_LEAF, batch.index + tree * p, batch.index))
    bvh = _BVH(jnp.asarray(batch.lo.reshape(b * m, w, 3)), jnp.asarray(batch.hi.reshape(b * m, w, 3)),
               jnp.asarray(batch.kind.reshape(b * m, w)), jnp.asarray(index.reshape(b * m, w).astype(np.int32)),
               jnp.asarray(batch.count.reshape(b * m, w)), jnp.asarray(batch.tri.reshape(b * p, 3, 3)),
               jnp.asarray(batch.prim.reshape(b * p)), width=w, depth=bucket.depth,
               max_leaf=bucket.max_leaf)
    return bvh, (np.arange(b) * m).astype(np.int32), (np.arange(b) * p).astype(np.int32)


class _Tree(NamedTuple):  # what the iteration caps read of one tree of the bucket
    num_nodes: int
    width: int
    depth: int


def _trace_forest(part: Batch, bucket: Bucket, ks: tuple, n: int, lanes: int, label,
                  declared) -> Results:
    """One chunk through the public program: brute force, F (cull none, distance x query) and
    R(k) (k x cull x query), the ``declared`` [cull, query] variants (the others blank: not
    run, not judged); results per tree, leaf ids in the tree's own triangle rows."""
    from trail import api, buckets

    bvh, roots, first_row = forest(part, bucket)
    bvh = buckets.bucket(bvh)
    b = len(roots)
    o = np.broadcast_to(ORIGIN, (b, 3)).copy()
    d = np.broadcast_to(DIRECTION, (b, 3)).copy()
    t0, t1 = np.zeros(b, np.float32), np.full(b, np.inf, np.float32)
    one = _Tree(bucket.nodes, bucket.width, bucket.depth)
    brute, brute_hits = _brute(part.tri, part.prim, label=label)

    def run(algorithm, **config):
        ci = 1 if config["cull"] is True else CULLS.index("none" if config["cull"] is False else config["cull"])
        if not declared[ci, QUERIES.index(config["query"])]:
            return Runs(**_blank((n,), bucket.record, np.float32))  # the kernels' dtype
        cap = (full_stack if algorithm == "full" else restart).iteration_cap(one)
        hit = api._bucketed(bvh, o, d, t0, t1, roots, lanes=lanes, algorithm=algorithm,
                            intersector="watertight", stats=True, record=bucket.record,
                            iterations=cap, **config)
        return _runs_of(hit, n, first_row[:n], config["query"])

    full = [[run("full", k=0, cull=c, query=q) for q in QUERIES] for c in (False, True)]
    rs = [[[run("restart", k=int(k), cull=c, query=q) for q in QUERIES] for c in CULLS] for k in ks]
    return Results(_brute_runs(brute, brute_hits, n), _stacked(full), _stacked(rs))


def _stacked(nested) -> Runs:
    """Nested lists of Runs [B] (any depth) as one Runs [B, ...] (the lists' axes after B)."""
    def arr(node, f):
        if isinstance(node, Runs):
            return getattr(node, f)
        return np.stack([arr(x, f) for x in node], axis=1)
    return Runs(*(arr(nested, f) for f in Runs._fields))


def _runs_of(hit, n, first_row, query) -> Runs:
    """A public :class:`trail.Hit` (stats and record on) of the first n rays as Runs; leaf ids
    back in each tree's own rows. ``n_hits`` is reported by the all-hits query alone (the
    public functions return it for that query only)."""
    s = hit.stats
    leaves = np.asarray(hit.record.leaves)[:n]
    leaves = np.where(leaves >= 0, leaves - first_row[:, None], leaves).astype(np.int32)
    bits = P.EVERY if query == ALL else np.uint8(P.EVERY & ~P.BIT["n_hits"])
    z = np.zeros(n, np.int32)
    return Runs(np.asarray(hit.t)[:n], np.asarray(hit.prim)[:n], np.asarray(hit.u)[:n],
                np.asarray(hit.v)[:n], np.asarray(hit.n_hits)[:n] if query == ALL else z,
                leaves, np.asarray(hit.record.n)[:n], np.asarray(s.steps)[:n],
                np.asarray(s.restarts)[:n], np.asarray(s.max_stack)[:n],
                np.asarray(s.exhausted)[:n], np.full(n, bits, np.uint8))


def _brute_runs(best, hits, n) -> Runs:
    z = np.zeros(n, np.int32)
    t = np.asarray(best.t)[:n]
    miss = t == np.inf
    return Runs(t, np.where(miss, -1, np.asarray(best.prim)[:n]).astype(np.int32),
                np.where(miss, 0, np.asarray(best.u)[:n]), np.where(miss, 0, np.asarray(best.v)[:n]),
                np.asarray(hits)[:n].astype(np.int32), np.zeros((n, 0), np.int32), z, z, z, z,
                z.astype(bool), np.full(n, P.BIT["u"] | P.BIT["v"] | P.BIT["n_hits"], np.uint8))
    # (t, prim, u, v and the number of triangles hit in [0, inf))


@functools.partial(jax.jit, static_argnames=("label",))
def _brute(tri, prim, *, label):
    """Brute force, the oracle: every triangle row of each tree against the one ray (the
    triangle test of trail.intersect over arrays [P, 3, 3], no BVH). ``label`` only names the
    compile (a planted fault compiles under its own, see properties.harness.compiled_as)."""
    del label

    def one(tri, prim):
        ray = intersect.make_ray(jnp.asarray(ORIGIN), jnp.asarray(DIRECTION), jnp.float32(0),
                                 jnp.float32(jnp.inf))
        p = tri.shape[0]
        return intersect.test_leaf(ray, tri, prim, 0, p, p, ray.tmax, "watertight")

    return jax.vmap(one)(tri, prim)


class ProtocolTraversal:
    """An implementation of :mod:`properties.protocol` (``trail prove --impl MODULE:NAME``) as
    the prover's traversal. Per configuration it hands the implementation the BVH arrays in the
    protocol's layout (cut to the tree's true width; padding rows are all-EMPTY, padding triangle
    rows have prim -1) and the one ray, for every k of the bounds and k = None (its full stack,
    cull none and distance), with each culling variant and query kind it declares: one
    :func:`properties.protocol.run_batch` per (k, cull, query) over the whole batch, so an
    implementation with ``trace_batch`` answers thousands of trees in one call (without it,
    one ``trace`` call per tree, the answers still gathered at once).

    The theorems are stated against the implementation's own full-stack mode: "brute force" in
    the :class:`Results` is its F (cull none, closest hit), compared with the configuration's own
    answer by its declared comparison (``"bitwise"``: t exactly; ``"prim"``: the same primitive,
    t within ``t_tolerance`` relative, see :attr:`t_tolerance`; with ``t_ties = "any"`` a tie
    in t may return any primitive hit at that t), and R(k), F+cull against it bit for bit (t,
    prim, u, v: one arithmetic). Variants it does not declare are never called and never judged
    (:attr:`declared`, which :func:`check` reads); fields it does not report are marked so
    (``Runs.reported``) and judged as :mod:`properties.reported` says, as ``trail check`` judges
    them. ``chunk``: trees per call at most."""

    def __init__(self, impl, chunk: int = 8192):
        from properties import protocol

        self.impl = protocol.validate(impl)
        # validate() makes sure they hold cull "none" and query "closest"
        self.culls, self.queries = protocol.culls_of(impl), protocol.queries_of(impl)
        compare, tol = protocol.compare_of(impl)
        self.t_tolerance = 0.0 if compare == "bitwise" else tol
        self.t_ties = protocol.intersector_of(impl)["t_ties"]
        self.chunk = int(chunk)
        self.declared = np.array([[c in self.culls and q in self.queries for q in QUERIES]
                                  for c in CULLS])

    def __call__(self, batch: Batch, bucket: Bucket, ks: Sequence[int]) -> Results:
        from properties import protocol

        ray = protocol.Rays(ORIGIN[None].copy(), DIRECTION[None].copy(), np.zeros(1, np.float32),
                            np.full(1, np.inf, np.float32))
        b, cap = len(batch.width), bucket.record
        full, rs = _blank((b, 2, 3), cap), _blank((b, len(ks), 3, 3), cap)
        cq = [(ci, c, qi, q) for ci, c in enumerate(CULLS) for qi, q in enumerate(QUERIES)
              if self.declared[ci, qi]]
        trees = [_arrays_of(batch, i) for i in range(b)]
        rays = [ray] * b
        for s in range(0, b, self.chunk):
            part, at = trees[s:s + self.chunk], slice(s, min(b, s + self.chunk))
            for ci, c, qi, q in cq:
                if ci < 2:
                    _put_all(full, (at, ci, qi), protocol.run_batch(self.impl, part, rays[:len(part)],
                                                                    k=None, cull=c, query=q))
                for ki, k in enumerate(ks):
                    _put_all(rs, (at, ki, ci, qi), protocol.run_batch(self.impl, part, rays[:len(part)],
                                                                      k=int(k), cull=c, query=q))
        brute = {f: x[:, 0, 0] for f, x in full.items()}
        # its F's closest-hit run stands in for brute force: no count of every triangle hit
        brute["reported"] = brute["reported"] & ~P.BIT["n_hits"]
        return Results(Runs(**brute), Runs(**full), Runs(**rs))


def _arrays_of(batch: Batch, i: int):
    """Configuration ``i`` of a batch as :class:`properties.protocol.Arrays`, cut to its width."""
    from properties import protocol

    w = int(batch.width[i])
    return protocol.Arrays(
        kind=np.ascontiguousarray(batch.kind[i, :, :w]), index=np.ascontiguousarray(batch.index[i, :, :w]),
        count=np.ascontiguousarray(batch.count[i, :, :w]), lo=np.ascontiguousarray(batch.lo[i, :, :w]),
        hi=np.ascontiguousarray(batch.hi[i, :, :w]), tri=np.ascontiguousarray(batch.tri[i]),
        prim=np.ascontiguousarray(batch.prim[i]), width=w, depth=int(batch.depth[i]))


def _put_all(runs: dict, at, r) -> None:
    """Protocol answers of one ray per tree (a harness.Result over the trees ``at[0]`` selects)
    into the arrays at index ``at``."""
    runs["t"][at], runs["prim"][at] = r.t, r.prim
    bits = 0
    for f, x in P.optional_of(r).items():
        if x is not None:
            runs[f][at] = x
            bits |= int(P.BIT[f])
    runs["reported"][at] = bits
    miss = runs["t"][at] == np.inf  # a miss has no barycentrics (as the kernels' results say)
    for f in ("u", "v"):
        runs[f][at] = np.where(miss, 0.0, runs[f][at])
    n = np.asarray(r.n_leaves, np.int32)
    runs["n_leaves"][at] = n  # more than the record holds: check() reads it as an overflow
    m = min(runs["leaves"].shape[-1], r.leaves.shape[1])
    rec = np.full((len(n), runs["leaves"].shape[-1]), -1, np.int32)
    rec[:, :m] = np.where(np.arange(m) < n[:, None], r.leaves[:, :m], -1)
    runs["leaves"][at] = rec


def _blank(shape, cap, dtype=np.float64) -> dict:
    """Arrays for the results of ``shape`` traversals: nothing reported, empty records."""
    out = {f: np.zeros(shape, dtype) for f in ("t", "u", "v")}
    out.update({f: np.zeros(shape, np.int32) for f in ("prim", "n_hits", "n_leaves", "steps",
                                                       "restarts", "max_stack")})
    out["exhausted"] = np.zeros(shape, bool)
    out["reported"] = np.zeros(shape, np.uint8)
    out["leaves"] = np.full(shape + (cap,), -1, np.int32)
    return out


# ------------------------------------------------------------------------------------ theorems
#
# Each check reads plain numpy results (Results) and returns a failure mask [B, K, 3, 3] over
# configurations x (k, cull, query): True where the theorem fails for that traversal. A failure
# that involves no R(k) (brute force, F) is marked on every variant.

THEOREMS = ("closest_hit", "visit_sets", "fixed_interval", "no_restart", "termination")

# the property of properties.theorems a repro file of each check replays
REPLAYS = {"closest_hit": "closest_hit_bit_identical",
           "visit_sets": "no_leaf_twice_and_visit_sets",
           "fixed_interval": "fixed_interval_same_visits",
           "no_restart": "enough_stack_means_no_restart",
           "termination": "terminates_within_bound"}


# leaf id -> its bit in a record's set; every id outside 0 ... 62 (never a row of a bounded
# tree: rows <= 48) shares bit 63, so an out-of-range id is in no set F's or R's ids can match
_BIT = np.concatenate([np.uint64(1) << np.arange(63, dtype=np.uint64), [np.uint64(1) << np.uint64(63)]])


def _seq_mask(leaves, n):
    """Bitmask (uint64) of the leaf ids in each record, and whether each record entry is valid."""
    valid = P.record_valid(leaves, n)
    ids = np.where((leaves >= 0) & (leaves < 63), leaves, 63)
    bits = np.where(valid, _BIT[ids], np.uint64(0))
    mask = bits[..., 0].copy()
    for i in range(1, bits.shape[-1]):  # an OR over a short last axis: faster unrolled
        mask |= bits[..., i]
    return mask, valid


def _twice(leaves, n):
    """A leaf twice in the record (fewer distinct ids than valid entries), or a record that
    overflowed, which implies it: the capacity is twice the leaves a tree can have."""
    cap = leaves.shape[-1]
    mask, valid = _seq_mask(leaves, n)
    return (np.bitwise_count(mask) < valid.sum(axis=-1)) | (n > cap)


def _subsequence(r_leaves, r_n, f_leaves, f_n, rows):
    """R's valid record entries appear in F's record in strictly increasing positions (given
    R's leaves are a subset of F's)."""
    cap = f_leaves.shape[-1]
    _, fv = _seq_mask(f_leaves, f_n)
    pos = np.full(f_leaves.shape[:-1] + (rows,), cap, np.int32)
    idx = np.where(fv, f_leaves, rows)  # invalid entries write to a dropped column
    pos_ext = np.concatenate([pos, np.full(pos.shape[:-1] + (1,), cap, np.int32)], axis=-1)
    np.put_along_axis(pos_ext, idx, np.broadcast_to(np.arange(cap, dtype=np.int32), idx.shape), axis=-1)
    pos_ext = np.broadcast_to(pos_ext, r_leaves.shape[:-1] + (rows + 1,))
    _, rv = _seq_mask(r_leaves, r_n)
    p = np.take_along_axis(pos_ext, np.where(rv, r_leaves, rows), axis=-1)
    inc = (p[..., 1:] > p[..., :-1]) | ~rv[..., 1:]
    return inc.all(axis=-1)


def _at(runs: Runs, *index) -> Runs:
    """The runs at ``index`` of their leading dimensions (the record axis kept)."""
    return Runs(*(np.asarray(getattr(runs, f))[index] for f in Runs._fields))


def check(res: Results, batch: Batch, ks: Sequence[int], *, judged: bool = False,
          t_tolerance: float = 0.0, declared=None, t_ties: str = "smaller-prim"):
    """The theorems on plain results (module docstring: Theorems checked). Returns {theorem:
    failure mask [B, K, 3, 3]}; with ``judged``, also {theorem: [B] whether the theorem judged
    the configuration at all} (no_restart only where some k >= F's deepest stack use).
    ``t_tolerance`` > 0: brute force's t need only lie within it (relative) of the
    configuration's own (an implementation compared by primitive, see ProtocolTraversal).
    ``declared`` [3, 3] (cull x query, default all): the variants that ran; a clause that
    compares a variant that did not is not judged, and no variant that did not is failed.
    ``t_ties`` "any" (an implementation's declaration): on a tie in t any primitive hit at that
    t is the configuration's answer, not only the smaller. Optional fields are judged where reported (:mod:`properties.reported`, the same clauses as
    :mod:`properties.theorems`)."""
    F, R, brute = res.full, res.restart, res.brute
    b = len(brute.t)
    shape = R.t.shape  # [B, K, 3, 3]
    dec = np.ones((3, 3), bool) if declared is None else np.asarray(declared, bool)
    k = np.asarray(ks, np.int32)[None, :, None, None]
    rows = batch.tri.shape[1]
    every = slice(None)
    out = {}

    def per_config(x):
        return np.broadcast_to(np.asarray(x).reshape((b,) + (1,) * 3), shape)

    def lead(runs: Runs, dims) -> Runs:  # [B, ...] -> [B, 1 x dims, ...]: against R's axes
        return Runs(*(np.expand_dims(np.asarray(getattr(runs, f)), tuple(range(1, 1 + dims)))
                      for f in Runs._fields))

    # closest hit: the realisation's own answer, then brute force = F = F+cull = R(k)
    with np.errstate(invalid="ignore"):
        near = (brute.t == batch.expect_t) | (np.abs(brute.t - batch.expect_t)
                                              <= t_tolerance * np.abs(batch.expect_t))
    realised = near & ((brute.prim == batch.expect_prim) | (_tied(batch, brute.prim) if t_ties == "any"
                                                           else False))
    f_bad = (P.hit_differs(_at(F, every, every, 0), lead(brute, 1), bits=True) & dec[:2, 0]).any(axis=1)
    r_bad = P.hit_differs(_at(R, every, every, every, 0), lead(brute, 2), bits=True)  # [B, K, 3]
    out["closest_hit"] = ~per_config(realised & ~f_bad) | np.broadcast_to(r_bad[..., None], shape)

    # visit sets on closest-hit queries: no leaf twice, F+cull <= R <= F, R's order in F's
    f0, fc, r0 = _at(F, every, 0, 0), _at(F, every, 1, 0), _at(R, every, every, every, 0)  # r0: [B, K, 3]
    f_mask, _ = _seq_mask(f0.leaves, f0.n_leaves)
    fc_mask, _ = _seq_mask(fc.leaves, fc.n_leaves)
    fc_mask = np.where(dec[1, 0], fc_mask, np.uint64(0))  # no F+cull: nothing R must visit
    r_mask, _ = _seq_mask(r0.leaves, r0.n_leaves)
    f_mask, fc_mask = f_mask[:, None, None], fc_mask[:, None, None]
    bad = _twice(r0.leaves, r0.n_leaves)
    bad |= (fc_mask & ~r_mask) != 0
    bad |= (r_mask & ~f_mask) != 0
    bad |= ~_subsequence(r0.leaves, r0.n_leaves, f0.leaves[:, None, None], f0.n_leaves[:, None, None], rows)
    bad_f = _twice(f0.leaves, f0.n_leaves) | ((fc_mask[:, 0, 0] & ~f_mask[:, 0, 0]) != 0)
    out["visit_sets"] = np.broadcast_to(bad[..., None], shape) | per_config(bad_f)

    # fixed interval (any, all): R = F+cull = F, leaf for leaf, hit for hit, count for count
    bad = np.zeros(shape, bool)
    bad_f = np.zeros(b, bool)
    for q in (1, 2):
        if not dec[0, q]:
            continue
        fq, fcq, rq = _at(F, every, 0, q), _at(F, every, 1, q), _at(R, every, every, every, q)  # rq: [B, K, 3]
        fq3 = lead(fq, 2)
        bad[..., q] |= (P.record_differs(rq, fq3) | P.hit_differs(rq, fq3, bits=True)
                        | P.count_differs(rq, fq3))
        if dec[1, q]:
            bad_f |= P.record_differs(fcq, fq) | P.hit_differs(fcq, fq, bits=True) | P.count_differs(fcq, fq)
    if dec[0, 1] and dec[0, 2]:
        bad_f |= P.occlusion_differs(_at(F, every, 0, 1), _at(F, every, 0, 2))
    if dec[0, 2]:  # every triangle hit in [0, inf) counted once: F's all-hits count = brute force's
        bad_f |= P.count_differs(_at(F, every, 0, 2), brute)
    out["fixed_interval"] = bad | per_config(bad_f)

    # enough stack: k >= F's deepest stack use -> no restart, same steps and leaves
    bad = np.zeros(shape, bool)
    seen_nr = np.zeros(b, bool)
    full_size = np.maximum(1, batch.depth * (batch.width - 1)).reshape(b, 1, 1)
    for c in (0, 1):  # R cull none vs F; R cull distance vs F+cull
        if not dec[c, 0]:
            continue
        fr = lead(_at(F, every, c), 1)  # [B, 1, 3]
        rr = _at(R, every, every, c)  # [B, K, 3]
        ok_k = (P.stack_use(fr, full_size) <= k[:, :, 0, 0][..., None]) & dec[c]
        bad[:, :, c] |= ok_k & (P.restarted(rr) | P.steps_differ(rr, fr) | P.record_differs(rr, fr))
        seen_nr |= ok_k.any(axis=(1, 2))
    out["no_restart"] = bad

    # termination and the step bound
    depth = batch.depth.reshape(b, 1, 1, 1)
    leaves = (batch.kind == K_LEAF).sum(axis=(1, 2)).reshape(b, 1, 1, 1)
    fs = lead(_at(F, every, 0), 2)  # [B, 1, 1, 3]
    bad = P.gave_up(R) | P.over_k(R, k) | P.restarts_over_steps(R, fs) | P.leaves_over_bound(R, leaves)
    bad[:, :, 0] |= P.over_full(_at(R, every, every, 0), _at(fs, every, every, 0))
    bad |= P.steps_over_bound(R, fs, depth, (np.arange(3) == 2).reshape(1, 1, 3, 1))
    out["termination"] = bad | per_config((P.gave_up(F) & dec[:2]).any(axis=(1, 2)))
    out = {t: m & dec for t, m in out.items()}  # a variant that did not run fails nothing
    if not judged:
        return out
    seen = {t: np.ones(b, bool) for t in THEOREMS}
    seen["no_restart"] = seen_nr
    seen["fixed_interval"] = np.full(b, bool(dec[0, 1] or dec[0, 2]))  # its queries declared
    return out, seen


def _tied(batch: Batch, prim) -> np.ndarray:
    """[B] whether ``prim`` is a primitive the configuration's ray hits at its closest t (a hit
    triangle of :func:`realise` lies in the plane x = its distance, its second vertex at y = 2;
    the ray runs along +x)."""
    tri = np.asarray(batch.tri)
    hit = (tri[:, :, 1, 1] == 2) & (np.asarray(batch.prim) >= 0)
    at_t = hit & (tri[:, :, 0, 0] == np.asarray(batch.expect_t)[:, None])
    return (at_t & (np.asarray(batch.prim) == np.asarray(prim)[:, None])).any(axis=1)


# ------------------------------------------------------------------------------------ the prover


class Counterexample(NamedTuple):
    theorem: str
    shape: tuple
    entries: np.ndarray
    hits: np.ndarray
    order: int
    k: int
    cull: str
    query: str
    values: int
    results: dict  # the failing configuration's numpy results, by traversal label
    rank: tuple = ()  # its place in the enumeration (shape, distinct values, index): smaller first

    def describe(self) -> str:
        lay = layout(self.shape)
        lines = [f"theorem {self.theorem} fails for R({self.k}) cull={self.cull} query={self.query}",
                 f"tree (width {lay.width}, depth {lay.depth}): {describe_shape(self.shape)}"]
        for i, (row, s, _) in enumerate(lay.hit):
            what = "node" if any(r == row and ss == s and k == K_NODE for r, ss, k, _, _ in lay.slots) else "leaf"
            lines.append(f"  node {row} slot {s} ({what}): entry distance {int(self.entries[i])}")
        j = 0
        for hit, first, c in lay.leaves:
            row, s, _ = lay.hit[hit]
            vals = [int(v) for v in self.hits[j:j + c]]
            j += c
            prims = [first + x if self.order == 0 else lay.rows - 1 - (first + x) for x in range(c)]
            txt = ", ".join(f"prim {p}: " + ("missed" if v >= self.values else f"hit at t={v}")
                            for p, v in zip(prims, vals))
            lines.append(f"  leaf at node {row} slot {s} (leaf id {first}): {txt}")
        for row, s, _ in lay.misses:
            lines.append(f"  node {row} slot {s}: a box the ray misses")
        lines.append("ray: origin (0, 0.5, 0.5), direction (1, 0, 0), interval [0, inf)")
        for label, r in self.results.items():
            if r is None:
                lines.append(f"  {label:>24}: not declared (not run)")
                continue
            if label == "brute force":
                lines.append(f"  {label:>24}: t={r['t']} prim={r['prim']}")
                continue
            got = {f: "?" if r[f] is None else r[f] for f in ("n_hits", "steps", "restarts",
                                                             "max_stack", "exhausted")}
            lines.append(f"  {label:>24}: t={r['t']} prim={r['prim']} hits={got['n_hits']} "
                         f"steps={got['steps']} restarts={got['restarts']} max_stack={got['max_stack']} "
                         f"exhausted={got['exhausted']} leaves={r['leaves']}")
        if any(r is not None and None in r.values() for r in self.results.values()):
            lines.append("  (?: a field the implementation does not report)")
        return "\n".join(lines)

    def case(self):
        return case_of(self.shape, self.entries, self.hits, self.order, self.k, self.values)


def _one(runs: Runs, index) -> dict:
    """One traversal's results for the report; a field it did not report is None."""
    r = {f: np.asarray(getattr(runs, f))[index] for f in Runs._fields}
    n = int(r["n_leaves"]) if np.ndim(r["n_leaves"]) == 0 else 0
    out = {"t": float(r["t"]), "prim": int(r["prim"]),
           "leaves": [int(x) for x in np.asarray(r["leaves"])[:min(n, np.size(r["leaves"]))]] + (
               ["..."] if n > np.size(r["leaves"]) else [])}
    for f, kind in (("n_hits", int), ("steps", int), ("restarts", int), ("max_stack", int),
                    ("exhausted", bool)):
        out[f] = kind(r[f]) if int(r["reported"]) & int(P.BIT[f]) else None
    return out


def _results_of(res: Results, i, ki, ci, qi, ks, declared=None) -> dict:
    """The failing configuration's traversals, by label; None for a variant the traversal does
    not declare (``declared`` [cull, query]; None: all), which never ran."""
    ran = (lambda c, q: True) if declared is None else (lambda c, q: bool(declared[c, q]))
    out = {"brute force": _one(res.brute, i),
           f"F {QUERIES[qi]}": _one(res.full, (i, 0, qi)),
           f"F+cull {QUERIES[qi]}": _one(res.full, (i, 1, qi)) if ran(1, qi) else None,
           f"R({ks[ki]}) {CULLS[ci]} {QUERIES[qi]}": _one(res.restart, (i, ki, ci, qi))}
    if qi != 0:
        out["F closest"] = _one(res.full, (i, 0, 0))
    return out


class Row(NamedTuple):
    """One line of the closing table: the configurations of one (width, leaves) bound."""

    width: int
    leaves: int
    configurations: int
    judged: dict  # theorem -> configurations it judged (no_restart: those with k >= F's stack)
    seconds: float


class Table(NamedTuple):
    rows: list
    configurations: int
    judged: dict
    seconds: float
    cpu_seconds: float

    def format(self) -> str:
        head = ["N", "leaves", "configurations"] + list(THEOREMS) + ["seconds"]
        body = [[str(r.width), str(r.leaves), str(r.configurations)]
                + [str(r.judged[t]) for t in THEOREMS] + [f"{r.seconds:.1f}"] for r in self.rows]
        body.append(["all", "", str(self.configurations)] + [str(self.judged[t]) for t in THEOREMS]
                    + [f"{self.seconds:.1f}"])
        widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
        line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))
        return "\n".join([line(head), line(["-" * w for w in widths])] + [line(b) for b in body])


def plan(bounds: Bounds, batch: int = 8192, limit: Optional[int] = None) -> list:
    """The batches of a run, in enumeration order: lists of shapes (those with configurations),
    the first small (1024 configurations, doubling up to ``batch``) so that a fault found early
    (often one that loops to the iteration cap, which makes its batch slow) is reported within
    seconds. ``limit``: only the shapes up to the one whose configurations reach it."""
    out, cur, n, total = [], [], 0, 0
    for shape in shapes(bounds):
        if limit is not None and total >= limit:
            break
        size = len(geometries(layout(shape).skeleton, bounds.values, bounds.prim_orders).order)
        if size == 0:
            continue
        cur.append(shape)
        n += size
        total += size
        if n >= min(batch, 1024 << len(out)):
            out.append(cur)
            cur, n = [], 0
    if cur:
        out.append(cur)
    return out


class Traced(NamedTuple):
    """One batch realised and traced (:func:`_trace_batch`), not yet judged."""

    meta: list  # [(shape, Geometry)] in batch order
    groups: list  # [(shape indices of one width, Batch, Results)]
    start: tuple  # (wall, CPU) time when the batch began


def _trace_batch(traversal, batch_shapes, bounds: Bounds, buckets: dict, ks) -> Traced:
    """Realise and trace one batch, its shapes of each width in their width's bucket
    (``buckets``: width -> :class:`Bucket`)."""
    start = time.time(), time.process_time()
    meta = [(s, geometries(layout(s).skeleton, bounds.values, bounds.prim_orders)) for s in batch_shapes]
    by_width = {}
    for i, (s, _) in enumerate(meta):
        by_width.setdefault(len(s), []).append(i)
    groups = []
    for w in sorted(by_width):
        idxs, bucket = by_width[w], buckets[w]
        bt = concat([realise(meta[i][0], meta[i][1], bounds.values, bucket) for i in idxs])
        groups.append((idxs, bt, traversal(bt, bucket, ks)))
    return Traced(meta, groups, start)


def _judge_batch(traced: Traced, traversal, ks) -> dict:
    """Check a traced batch; a picklable summary (what :func:`prove` merges): per shape its
    row key, configurations and judged counts, and per failing theorem its smallest failing
    configuration of the batch, ranked (shape in the batch, distance values used,
    configuration of the shape)."""
    meta = traced.meta
    declared = getattr(traversal, "declared", None)  # [cull, query] that ran (None: all)
    per_shape = [None] * len(meta)
    judged = {t: 0 for t in THEOREMS}
    failing, n = {}, 0
    for idxs, bt, res in traced.groups:
        n += len(bt.width)
        fails, seen = check(res, bt, ks, judged=True, t_tolerance=getattr(traversal, "t_tolerance", 0.0),
                            declared=declared, t_ties=getattr(traversal, "t_ties", "smaller-prim"))
        sizes = [len(meta[i][1].order) for i in idxs]
        which = np.repeat(np.asarray(idxs), sizes)  # the shape's place in the batch
        offset = np.cumsum([0] + sizes)
        used = np.concatenate([meta[i][1].used for i in idxs])
        for gi, i in enumerate(idxs):
            s, g = meta[i]
            per_shape[i] = ((len(s), _leaf_slots(s)), len(g.order),
                            {t: int(seen[t][offset[gi]:offset[gi + 1]].sum()) for t in THEOREMS})
        for t in THEOREMS:
            judged[t] += int(seen[t].sum())
            f = fails[t].any(axis=(1, 2, 3))
            if not f.any():
                continue
            cand = np.flatnonzero(f)
            best = int(cand[np.lexsort((cand, used[cand], which[cand]))[0]])
            j = best - int(offset[idxs.index(int(which[best]))])
            rank = (int(which[best]), int(used[best]), j)
            if t in failing and failing[t][:3] <= rank:
                continue
            ki, ci, qi = (int(x) for x in np.argwhere(fails[t][best])[0])
            failing[t] = (*rank, ki, ci, qi, _results_of(res, best, ki, ci, qi, ks, declared))
    return {"n": n, "per_shape": per_shape, "seconds": time.time() - traced.start[0],
            "cpu": time.process_time() - traced.start[1], "judged": judged, "failing": failing}


def _run_batch(traversal, batch_shapes, bounds: Bounds, buckets: dict, ks) -> dict:
    """Realise, trace and check one batch: :func:`_judge_batch`'s summary."""
    return _judge_batch(_trace_batch(traversal, batch_shapes, bounds, buckets, ks), traversal, ks)


_WORKER = {}


def _worker_init(traversal):
    _WORKER["traversal"] = traversal


def _worker_batch(args):
    return _run_batch(_WORKER["traversal"], *args)


def prove(bounds: Bounds, *, traversal=None, stop_at_first: bool = True, progress=None,
          batch: int = 8192, limit: Optional[int] = None, workers: int = 1):
    """Check every configuration within ``bounds``, smallest first. ``traversal``: a
    :class:`KernelTraversal` (default) or any callable with its signature. ``progress``: a
    callable(done, total, seconds) or None. ``limit``: stop after the shape whose
    configurations reach this many (a partial run, counted as such). Returns
    (:class:`Table`, [:class:`Counterexample`], smallest first): with ``stop_at_first`` the run
    ends with the first batch that fails, and each theorem failing there gives its smallest
    failing configuration; otherwise the whole run goes on and each theorem gives its first.
    Batches follow the enumeration order (smallest shapes first, :func:`plan`), so the first
    counterexample is a smallest one: every configuration before its batch passed.

    ``workers`` > 1: the batches run in that many spawned processes (each builds the pickled
    traversal once and compiles once); their summaries are merged in batch order and the run
    stops at the same batch, so the counterexamples and counts are those of ``workers=1``. A
    fault planted by monkeypatching this process does not reach them."""
    traversal = KernelTraversal() if traversal is None else traversal
    workers = int(workers)
    if workers < 1:
        raise ValueError(f"workers={workers} must be >= 1")
    if limit is not None and int(limit) < 1:
        raise ValueError(f"limit={limit} must be >= 1 (configurations to check)")
    if int(batch) < 1:
        raise ValueError(f"batch={batch} must be >= 1")
    buckets = {w: bucket_of(bounds, w) for w in range(bounds.min_width, bounds.max_width + 1)}
    ks = bounds.ks
    total = count(bounds) if limit is None else min(limit, count(bounds))
    judged = {t: 0 for t in THEOREMS}
    rows = {}
    found = {}
    t0, c0 = time.time(), time.process_time()
    state = {"done": 0, "shapes": 0, "worker_cpu": 0.0}
    batches = plan(bounds, batch, limit)

    def merge(batch_shapes, s):
        for key, n, seen in s["per_shape"]:
            r = rows.setdefault(key, [0, {t: 0 for t in THEOREMS}, 0.0])
            r[0] += n
            r[2] += s["seconds"] * n / s["n"]
            for t in THEOREMS:
                r[1][t] += seen[t]
        for t in THEOREMS:
            judged[t] += s["judged"][t]
            if t in found or t not in s["failing"]:
                continue
            w, used, j, ki, ci, qi, results = s["failing"][t]
            shape = batch_shapes[w]
            geo = geometries(layout(shape).skeleton, bounds.values, bounds.prim_orders)
            found[t] = Counterexample(t, shape, geo.entries[j], geo.hits[j], int(geo.order[j]),
                                      ks[ki], CULLS[ci], QUERIES[qi], bounds.values, results,
                                      (state["shapes"] + w, used, j))
        state["done"] += s["n"]
        state["shapes"] += len(batch_shapes)
        state["worker_cpu"] += s["cpu"] if workers > 1 else 0.0
        if progress is not None:
            progress(state["done"], total, time.time() - t0)
        # batches follow the shape order, so the first failing batch holds a smallest
        # counterexample (every configuration before it passed)
        return (found and stop_at_first) or (limit is not None and state["done"] >= limit)

    if workers == 1:
        # a pipeline of two: the next batch traces (XLA's threads) while a thread checks this
        # one (numpy), so neither waits for the other; merged in batch order, as below
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(1) as judge:
            pending, last = None, time.time()
            for bs in batches + [None]:
                job = None if bs is None else judge.submit(
                    _judge_batch, _trace_batch(traversal, bs, bounds, buckets, ks), traversal, ks)
                if pending is not None:
                    s = pending[1].result()
                    s["seconds"], last = time.time() - last, time.time()  # its share of the wall
                    if merge(pending[0], s):
                        if job is not None:
                            job.cancel()
                        break
                pending = (bs, job)
    else:
        import multiprocessing as mp

        # imap keeps batch order; terminate() stops the batches still running past the stop
        pool = mp.get_context("spawn").Pool(workers, _worker_init, (traversal,))
        try:
            jobs = pool.imap(_worker_batch, [(bs, bounds, buckets, ks) for bs in batches], chunksize=1)
            for bs, s in zip(batches, jobs):
                if merge(bs, s):
                    break
        finally:
            pool.terminate()
            pool.join()
    table = Table([Row(w, l, r[0], r[1], r[2]) for (w, l), r in sorted(rows.items())],
                  state["done"], judged, time.time() - t0,
                  time.process_time() - c0 + state["worker_cpu"])  # workers: their batches' CPU
    return table, sorted(found.values(), key=lambda c: c.rank)


# ------------------------------------------------------------------------------------ repro files


def write_repro(ce: Counterexample, path, *, bounds: Optional[Bounds] = None, found_with=None,
                impl=None):
    """Write a counterexample as a repro file (fuzz/repro.py's format) for the property of
    properties.theorems that replays its theorem (:data:`REPLAYS`), with the traversals that
    property runs on it now (whatever properties.harness.trace is: under a planted fault, the
    fault; with ``impl``, a properties.Traversal or its MODULE:NAME, that implementation's calls,
    and the file records it) and the prover's description as the error. ``trail replay PATH``
    replays it."""
    from fuzz import repro

    case = ce.case()
    prop = REPLAYS[ce.theorem]
    cap = repro.capture(case, prop, impl=impl)
    note = (f"Smallest counterexample of trail prove ({'bounds ' + bounds.name if bounds else ''}) to "
            f"its theorem {ce.theorem}, failing for R({ce.k}) cull={ce.cull} query={ce.query}; "
            f"replays as {prop} with k={ce.k}"
            + ("" if cap.error is not None else
               " (which does not fail on it now: the prover's check is stricter, see error)"))
    return repro.save(case, prop, cap, path, note=note, found_with=found_with,
                      error=ce.describe(), expect="fail" if cap.error is not None else "pass",
                      impl=impl)


# ------------------------------------------------------------------------------------ trail prove


def _progress(out):
    def show(done, total, seconds):
        rate = done / max(seconds, 1e-9) * 60
        eta = max(total - done, 0) / max(rate, 1e-9) * 60
        line = (f"\r{done:,}/{total:,} configurations  {rate:,.0f}/min  "
                f"ETA {int(eta // 60)}:{int(eta % 60):02d}   ")
        out.write(line if out.isatty() else line.lstrip("\r") + "\n")
        out.flush()
    return show


def add_arguments(p):
    from trail.cli import number

    p.add_argument("--bounds", choices=sorted(BOUNDS), default="ci",
                   help="a named bound set (default ci: 1,346,653 configurations, N = 2...3, leaves of up to two triangles; see docs/prove.md)")
    for f in dataclasses.fields(Bounds):
        if f.name != "name":
            p.add_argument(f"--{f.name.replace('_', '-')}", type=number(int), default=None,
                           help=f"override the bound {f.name}")
    p.add_argument("--all", action="store_true",
                   help="go on after the first failing batch (the first counterexample of every theorem)")
    p.add_argument("--limit", type=number(int, least=1), default=None,
                   help="stop after the tree shape whose configurations reach this many (>= 1)")
    p.add_argument("--chunk", type=number(int, least=1), default=4096,
                   help="configurations per compiled call")
    p.add_argument("--workers", type=number(int, least=1), default=1,
                   help="processes (one per core): the batches split between them, each compiles "
                        "once; the same counterexamples and counts as with 1")
    p.add_argument("--repro-dir", default="fuzz/found", help="where counterexamples are written")
    p.add_argument("--impl", default=None, metavar="MODULE:NAME",
                   help="prove an external properties.Traversal instead of trail's kernels (one "
                        "trace_batch call per variant and --chunk trees where it has one, else one "
                        "trace call per tree and variant: then use --limit or --bounds tiny)")
    return p


def stated(traversal) -> tuple:
    """The theorems ``traversal`` is judged on: all, except fixed_interval for an
    implementation that declares neither the any-hit nor the all-hits query."""
    queries = getattr(traversal, "queries", QUERIES)
    return tuple(t for t in THEOREMS if t != "fixed_interval" or {"any", "all"} & set(queries))


def run_from_args(args) -> int:
    over = {f.name: getattr(args, f.name) for f in dataclasses.fields(Bounds)
            if f.name != "name" and getattr(args, f.name, None) is not None}
    base = BOUNDS[args.bounds]
    out = sys.stdout
    impl = None
    try:
        bounds = dataclasses.replace(base, name=base.name if not over else f"{base.name}+", **over)
        if getattr(args, "impl", None):
            from properties import protocol

            impl = protocol.load(args.impl)
            traversal = ProtocolTraversal(impl, chunk=args.chunk)
        else:
            traversal = KernelTraversal(args.chunk)
    except ValueError as e:
        print(f"trail prove: {e}", file=sys.stderr)
        return 2
    total = count(bounds)
    out.write(f"trail prove: bounds {bounds.name}: {bounds.describe()}\n"
              f"{total:,} configurations, each with R(k) for k = 0...{bounds.max_depth + 1} x (closest "
              f"hit x cull none/distance/parent, any hit, all hits), F (closest, any, all), F+cull "
              f"(closest) and brute force: every variant the public functions run, through the "
              f"program they run (one per width, k and variant)\n"
              if impl is None else
              f"{total:,} configurations of implementation {args.impl}, each with R(k) for k = "
              f"0...{bounds.max_depth + 1} and F (k=None) x cull {'/'.join(traversal.culls)} x query "
              f"{'/'.join(traversal.queries)}, checked against its own F (cull none, closest hit)\n")
    try:
        table, found = prove(bounds, traversal=traversal, stop_at_first=not args.all,
                             progress=_progress(out), limit=args.limit, workers=args.workers)
    except ValueError as e:  # an argument out of range, or an implementation's malformed answer
        print(f"\ntrail prove: {e}", file=sys.stderr)
        return 2
    out.write("\n" + table.format() + "\n")
    out.write(f"{table.configurations:,} configurations in {table.seconds:.1f} s "
              f"({table.configurations / max(table.seconds, 1e-9) * 60:,.0f}/min wall, "
              f"{table.configurations / max(table.cpu_seconds, 1e-9) * 60:,.0f} per CPU-minute)\n")
    idle = [t for t in stated(traversal) if table.judged[t] == 0]
    for t in idle:  # nothing judged is not a proof
        out.write(f"NOT JUDGED: theorem {t} judged no configuration"
                  + (" (its precondition, k >= F's stack use, never held: F's max_stack not "
                     "reported, and no k reaches the full stack's size depth * (N - 1))"
                     if t == "no_restart" else "") + "\n")
    if not found and not idle:
        verdict = "every configuration" if table.configurations == total else "every configuration checked"
        out.write(f"PROVED for {verdict} within the bounds: no theorem fails.\n")
        return 0
    if not found:
        return 1
    import pathlib

    for ce in found:
        tag = "" if impl is None else "-" + args.impl.split(":")[-1]
        path = pathlib.Path(args.repro_dir) / f"prove-{bounds.name}-{ce.theorem}{tag}.json"
        out.write(f"\nCOUNTEREXAMPLE ({ce.theorem}):\n{ce.describe()}\n")
        try:
            how = f"trail prove --bounds {bounds.name}" + (f" --impl {args.impl}" if impl else "")
            written = write_repro(ce, path, bounds=bounds, found_with=how, impl=impl)
            out.write(f"repro file: {written} (trail replay {written})\n")
        except Exception as e:  # the description above is the report; a repro is a convenience
            out.write(f"could not write a repro file: {type(e).__name__}: {e}\n")
    return 1
