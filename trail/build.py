"""Building a wide BVH over a triangle mesh: a binned-SAH binary build, then a greedy collapse.

Pipeline (no Python loop runs per triangle or per node):

1. :func:`binary_sah` builds a binary tree over per-triangle boxes, one *level* at a time: every
   open node of the level is binned (``bins`` equal-width centroid bins on each axis), its best
   SAH split is chosen, and all its triangles are partitioned at once (a stable partition
   within each node), in runs of whole nodes of ~16k triangles (:data:`SPLIT_CHUNK`). Nodes
   are numbered in breadth-first order. The level loop runs as compiled code
   (:mod:`trail.build_kernels`, numba) that performs the numpy path's floating-point
   operations in the same order, so the tree is the numpy path's, field for field
   (``compiled=False`` runs the numpy path: the reference, ``tests/test_build_kernels.py``).
   ``build(..., method="morton")`` uses :func:`binary_morton` instead: the centroids are sorted
   once by Morton code and every split is a position of that order chosen by the SAH among a
   few radix cuts, so no primitive moves (numpy loops: slower than the compiled default now,
   at a higher SAH cost: ``python scripts/build_speed.py --methods sah morton --quality``).
   ``build(..., method="ploc")`` uses :func:`binary_ploc` instead: PLOC (Meister and Bittner,
   IEEE TVCG 2018), bottom-up clustering of the Morton-sorted primitives by mutual nearest
   neighbours within a radius of :data:`PLOC_RADIUS`, leaves chosen bottom-up by the SAH, and
   the top :data:`PLOC_TOP` clusters joined by :func:`binary_sah` over their boxes. Measured
   with ``python scripts/build_speed.py --methods sah ploc morton --widths 2 4 8 [--quality]``
   (one idle core of the 2-core machine): on the 1.3M-triangle
   ``icosphere(subdivisions=8)`` at width 8 the whole ``build`` (validation included) runs
   1.1-1.4x as fast as ``"sah"`` (0.68-0.77M triangles/s against 0.55-0.57M), binary SAH cost
   +6.2% (53.69 against 50.56); on the seven shared meshes -0.1% ... +4.3% (bunny: 28.27
   against 27.11), and no faster than ``"sah"``. It is not the default: the sphere is more
   than 5% worse than the binned SAH.
   A PLOC tree too deep for the restart trail (:func:`trail.bvh.max_depth`) is rebuilt by the
   binned SAH, so every mesh that builds with ``"sah"`` builds with ``"ploc"``.
2. :func:`collapse` turns the binary tree into an N-wide tree (N = 2 ... 16): each wide node
   starts with the two children of a binary node and repeatedly replaces the interior child of
   largest surface area by its two children while slots remain (compiled as well; the numpy
   path, a level of wide nodes at a time, is the reference).
3. :func:`build` rounds the float64 boxes outward to the BVH dtype (:func:`round_outward`) and
   makes the :class:`~trail.bvh.BVH` with :func:`~trail.bvh.from_arrays`.

Boxes are exact: the vertices are rounded to ``dtype`` first and the stored triangles are those
rounded vertices, boxes are unions of them computed in float64, then rounded outward.

Where the time goes (``python scripts/build_phases.py``: the phases of ``build`` one by one,
then ``validate``; numbers in the README's "Build speed" section, from
``python scripts/build_speed.py``): on a million triangles most of it is the level loop of
:func:`binary_sah` (about 20 levels, each touching every open triangle once to bin it on three
axes and once to move it, about 85% of the build), then the collapse, the arrays and the
validation (a compiled pass, :mod:`trail.validity`). The first build in a process loads the
compiled loops from numba's cache beside :mod:`trail.build_kernels` and :mod:`trail.validity`
(compiling them, about 7.6 s, when it is empty).
"""

from __future__ import annotations

import dataclasses
import numbers
import sys

import numpy as np

from .bvh import BVH, EMPTY, LEAF, MAX_LEAF, MAX_WIDTH, MIN_WIDTH, NODE, from_arrays, max_depth

TRAVERSAL_COST = 1.0  # SAH cost of visiting a node, relative to intersecting one triangle
MAX_BINS = 1024
# Scene extent and coordinate magnitude where float32 triangle and box tests keep their products
# normal: the triangle test multiplies ray-relative coordinates, and XLA's CPU code flushes
# subnormals to zero. Measured (python scripts/scale_range.py): every probe ray hits the bunny
# scaled to an extent of 1.7e-17 ... 1.7e20 and none at 1.7e-18 or 1.7e22; the range keeps
# margins of 17x and 170,000x. The property harness judges float32 answers inside this range.
FLOAT32_RANGE = (1e-15, 1e15)
SPAN = 4.0  # exceeds the spread of coordinates normalised to the root box, all in [-1, 1]
# items per run of whole nodes in a level of binary_sah (trail.build._split_level): the run's
# swept areas are one array, shifted node by node by SPAN, and those shifts round, so the
# compiled loop (trail.build_kernels) follows the same runs
SPLIT_CHUNK = 1 << 14


# ---------------------------------------------------------------------------------------------
# boxes


def surface_area(lo, hi):
    """Surface area of boxes lo, hi [..., 3] -> [...]; an empty box (lo > hi) has area 0."""
    d = np.maximum(np.asarray(hi, np.float64) - np.asarray(lo, np.float64), 0.0)
    return 2.0 * (d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0])


def round_outward(lo, hi, dtype):
    """Round float64 boxes lo, hi [..., 3] to ``dtype`` so that they only grow: the rounded lo is
    <= lo and the rounded hi is >= hi (one np.nextafter step where rounding went inward).
    Infinities (EMPTY slots) are kept. Returns (lo, hi) as ``dtype`` arrays."""
    lo64, hi64 = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    with np.errstate(over="ignore"):
        lo_d, hi_d = lo64.astype(dtype), hi64.astype(dtype)
    if np.array_equal(lo_d, lo64) and np.array_equal(hi_d, hi64):
        return lo_d, hi_d  # exact (as every box of build(): unions of dtype vertices)
    down = lo_d.astype(np.float64) > lo64
    up = hi_d.astype(np.float64) < hi64
    lo_d[down] = np.nextafter(lo_d[down], dtype(-np.inf))
    hi_d[up] = np.nextafter(hi_d[up], dtype(np.inf))
    return lo_d, hi_d


# ---------------------------------------------------------------------------------------------
# binary SAH build


@dataclasses.dataclass(frozen=True)
class BinaryTree:
    """A binary BVH over primitives, every node before its children (node 0 is the root);
    :func:`binary_sah` and :func:`binary_morton` number them breadth-first.

    ``lo``, ``hi`` [B, 3] float64 node boxes; ``left``, ``right`` [B] int64 child nodes (both -1
    for a leaf); ``start``, ``count`` [B] int64: the node's primitives are
    ``perm[start:start + count]``; ``perm`` [P] int64 primitive ids in leaf order; ``levels``:
    levels of nodes, leaves included (0 for an empty tree, 1 for a single leaf).
    """

    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray
    right: np.ndarray
    start: np.ndarray
    count: np.ndarray
    perm: np.ndarray
    levels: int

    @property
    def num_nodes(self) -> int:
        return int(self.left.shape[0])

    @property
    def is_leaf(self) -> np.ndarray:
        return self.left < 0


def binary_sah(lo, hi, *, max_leaf: int = 4, bins: int = 16, compiled: bool = True) -> BinaryTree:
    """Binned-SAH binary BVH over primitive boxes lo, hi [P, 3] (finite; float32 boxes are
    exact in float64 and give the tree of their float64 values).

    Every node with more than ``max_leaf`` primitives is split; a node with at most
    ``max_leaf`` becomes a leaf unless the best split is cheaper by the SAH (traversal cost
    :data:`TRAVERSAL_COST`, one per primitive intersection). Split candidates are the planes
    between equal-width bins of the node's centroid bounds on each axis (``min(bins, count)``
    bins); ties go to the lowest axis, then the lowest plane. A node whose centroids all
    coincide is split at its middle primitive. The SAH works on coordinates normalised to the
    root box; the returned node boxes are exact unions of the input boxes. Deterministic: the
    result is a pure function of the input.

    ``compiled``: run the level loop as compiled code (:func:`trail.build_kernels.levels`,
    numba; most of the whole build's 3.8-8.5x in ``python scripts/build_speed.py``, sah against
    sah-numpy); ``False`` runs it as numpy arrays over each level's nodes, the reference that
    the compiled loop equals field for field (``tests/test_build_kernels.py``).
    """
    lo, hi = np.asarray(lo), np.asarray(hi)
    if lo.dtype != np.float32 or hi.dtype != np.float32:  # float32 boxes are read as float64
        lo, hi = lo.astype(np.float64), hi.astype(np.float64)
    lo, hi = np.ascontiguousarray(lo), np.ascontiguousarray(hi)
    p = lo.shape[0]
    perm = np.arange(p, dtype=np.int64)
    if p == 0:
        z, e = np.zeros((0, 3)), np.zeros(0, np.int64)
        return BinaryTree(z, z, e, e, e, e, perm, 0)
    low, high = _scene_bounds(lo, hi, compiled)  # (float64, exact)
    mid = 0.5 * (low + high)
    half = 0.5 * float((high - low).max()) or 1.0
    if compiled:
        from . import build_kernels

        geom = build_kernels.geometry(lo, hi, mid, half)
        left, right, start, count, perm, per_level = build_kernels.levels(
            geom, max_leaf, bins, SPAN, SPLIT_CHUNK)
        box_lo, box_hi = build_kernels.node_boxes(lo, hi, left, right, start, count, perm)
        return BinaryTree(box_lo, box_hi, left, right, start, count, perm,
                          levels=int(per_level.size))
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    # the open nodes of one level, in perm order: rows seg_start ... + seg_count of perm;
    # their primitives' ids, and normalised box lo, -hi and centroid [9, n], grouped by node
    items = perm.copy()
    geom = np.concatenate([(lo - mid).T / half, (mid - hi).T / half], axis=0)
    geom = np.concatenate([geom, 0.5 * (geom[:3] - geom[3:])], axis=0)
    seg_start = np.zeros(1, np.int64)
    seg_count = np.full(1, p, np.int64)
    base = 0  # node id of the level's first open node (breadth-first numbering)
    out = dict(left=[], right=[], start=[], count=[])
    while True:
        s_n = seg_count.size
        split, n_left, items, geom = _split_level(items, geom, seg_count, max_leaf, bins)
        perm[np.repeat(seg_start - np.cumsum(seg_count) + seg_count, seg_count)
             + np.arange(items.size)] = items

        # children of the split nodes, numbered after this level
        k = np.flatnonzero(split)
        left = np.full(s_n, -1, np.int64)
        left[k] = base + s_n + 2 * np.arange(k.size)
        right = np.where(left >= 0, left + 1, -1)
        for key, value in (("left", left), ("right", right), ("start", seg_start),
                           ("count", seg_count)):
            out[key].append(value)
        if not k.size:
            break
        base += s_n
        keep = np.repeat(split, seg_count)
        items, geom = items[keep], geom[:, keep]
        nl = n_left[k]
        seg_start = np.stack([seg_start[k], seg_start[k] + nl], axis=1).ravel()
        seg_count = np.stack([nl, seg_count[k] - nl], axis=1).ravel()
    levels = [v.size for v in out["left"]]
    tree = {key: np.concatenate(v) for key, v in out.items()}
    box_lo, box_hi = _node_boxes(lo[perm], hi[perm], tree, levels)
    return BinaryTree(box_lo, box_hi, **tree, perm=perm, levels=len(levels))


def sah_cost(tree: BinaryTree) -> float:
    """SAH cost of a binary tree relative to its root box: the sum over interior nodes of
    :data:`TRAVERSAL_COST` times their area, plus over leaves of area times count, over the
    root's area (the expected cost of a ray that hits the root, by the SAH's assumptions)."""
    if tree.num_nodes == 0:
        return 0.0
    area = surface_area(tree.lo, tree.hi)
    inner = tree.left >= 0
    return float((TRAVERSAL_COST * area[inner].sum() + (area[~inner] * tree.count[~inner]).sum())
                 / max(area[0], 1e-300))


# ---------------------------------------------------------------------------------------------
# Morton-order SAH build (method="morton"): items sorted once, never moved


MORTON_BITS = 21  # per axis: 63-bit codes
MORTON_CUT_BITS = 2  # radix levels of a node's range that give its candidate cuts (3 cuts)


def morton_codes(lo, hi):
    """63-bit Morton codes [P] uint64 of the box centroids lo, hi [P, 3], quantised to
    :data:`MORTON_BITS` bits per axis over the centroids' bounding box."""
    c = 0.5 * (np.asarray(lo, np.float64) + np.asarray(hi, np.float64))
    c_lo, extent = c.min(axis=0), np.ptp(c, axis=0)
    scale = np.where(extent > 0, ((1 << MORTON_BITS) - 1) / np.where(extent > 0, extent, 1), 0)
    q = np.minimum(((c - c_lo) * scale).astype(np.uint64), np.uint64((1 << MORTON_BITS) - 1))
    code = np.zeros(q.shape[0], np.uint64)
    for axis in range(3):
        x = q[:, axis]
        for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                            (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
            x = (x | (x << np.uint64(shift))) & np.uint64(mask)
        code |= x << np.uint64(2 - axis)
    return code


def binary_morton(lo, hi, *, max_leaf: int = 4) -> BinaryTree:
    """Binary BVH over primitive boxes lo, hi [P, 3] whose every split is a position of the
    Morton order of the centroids (:func:`morton_codes`, one stable argsort).

    A node is a range ``[s, e)`` of that order. Its candidate cuts are the radix boundaries of
    the top :data:`MORTON_CUT_BITS` bits in which its first and last codes differ (Karras' LBVH
    split is the first of them) and its middle position; the SAH (as in :func:`binary_sah`:
    leaf cost = count, split cost = :data:`TRAVERSAL_COST` + area-weighted counts) picks among
    them (ties: the lowest position), and a node with at most ``max_leaf`` primitives stays a
    leaf unless a cut is cheaper. Boxes of the pieces between cuts come from one
    ``minimum.reduceat`` / ``maximum.reduceat`` per level over the sorted boxes; children's
    boxes are prefix / suffix unions of pieces. Node boxes are exact unions of the input boxes
    (min / max in the input dtype). Deterministic; nodes in breadth-first order.
    """
    lo, hi = np.asarray(lo), np.asarray(hi)
    p = lo.shape[0]
    if p == 0:
        z, e = np.zeros((0, 3)), np.zeros(0, np.int64)
        return BinaryTree(z, z, e, e, e, e, np.zeros(0, np.int64), 0)
    code = morton_codes(lo, hi)
    perm = np.argsort(code, kind="stable").astype(np.int64)
    code = code[perm]
    slo, shi = lo[perm].astype(np.float64), hi[perm].astype(np.float64)  # exact
    m = 1 << MORTON_CUT_BITS  # candidate cuts per node: the radix cuts and the middle
    start = np.zeros(1, np.int64)
    count = np.full(1, p, np.int64)
    base = 0
    out = dict(lo=[], hi=[], left=[], right=[], start=[], count=[])
    # the node boxes of one level come from its parent level (the root's from the whole array)
    node_lo, node_hi = slo.min(axis=0)[None], shi.max(axis=0)[None]
    while True:
        k_n = start.size
        end = start + count
        open_ = count >= 2
        ko = np.flatnonzero(open_)
        if not ko.size:  # only single-primitive leaves left
            none = np.full(k_n, -1, np.int64)
            for key, value in (("lo", node_lo), ("hi", node_hi), ("left", none),
                               ("right", none), ("start", start), ("count", count)):
                out[key].append(value)
            break
        s, e = start[ko], end[ko]
        first, last = code[s], code[e - 1]
        diff = first ^ last
        # highest differing bit b (-1 when all codes coincide), by a binary search over shifts
        b = np.full(ko.size, -1, np.int64)
        rest = diff.copy()
        for sh in (32, 16, 8, 4, 2, 1):
            big = rest >= (np.uint64(1) << np.uint64(sh))
            b += np.where(big, sh, 0)
            rest = np.where(big, rest >> np.uint64(sh), rest)
        b += (rest > 0)
        low = np.maximum(b - (MORTON_CUT_BITS - 1), 0)  # lowest radix bit of the cuts
        n_bits = b - low + 1  # 0 ... MORTON_CUT_BITS
        prefix = np.where(b >= 0, (first >> (b + 1).astype(np.uint64)) << (b + 1).astype(np.uint64),
                          first)
        j = np.arange(1, 1 << MORTON_CUT_BITS, dtype=np.uint64)
        target = prefix[:, None] + (j[None, :] << low.astype(np.uint64)[:, None])
        cuts = np.searchsorted(code, target.ravel(), side="left").reshape(ko.size, -1)
        valid = (j[None, :] < (np.uint64(1) << n_bits.astype(np.uint64))[:, None])
        cuts = np.where(valid, np.clip(cuts, s[:, None], e[:, None]), e[:, None])
        cuts = np.concatenate([cuts, (s + count[ko] // 2)[:, None]], axis=1)
        cuts.sort(axis=1)
        # boundaries per node: s, the distinct inner cuts, e
        bnd = np.concatenate([s[:, None], cuts, e[:, None]], axis=1)  # [K, m + 2]
        keep = np.ones(bnd.shape, bool)
        keep[:, 1:] = bnd[:, 1:] > bnd[:, :-1]
        keep[:, -1] = True  # e, deduplicated against the next node's s below
        flat = bnd[keep]  # ascending (nodes in order); a node's e may be the next node's s
        uniq = flat[np.concatenate([[True], flat[1:] != flat[:-1]])]
        uniq = uniq[uniq < p]
        plo = np.minimum.reduceat(slo, uniq, axis=0)
        phi = np.maximum.reduceat(shi, uniq, axis=0)
        # pieces of node i: the boundaries before e, at uniq positions searchsorted(uniq, ...)
        inner = bnd[:, :-1]
        inner_keep = keep[:, :-1] & (inner < e[:, None])  # a cut at e starts no piece of it
        pos = np.searchsorted(uniq, inner)
        big = np.where(inner_keep[..., None], plo[np.minimum(pos, uniq.size - 1)], np.inf)
        bhi = np.where(inner_keep[..., None], phi[np.minimum(pos, uniq.size - 1)], -np.inf)
        # left box after piece t = prefix union; right box from piece t + 1 = suffix union
        llo, lhi, rlo, rhi = big.copy(), bhi.copy(), big.copy(), bhi.copy()
        for col in range(1, m + 1):  # a few columns: faster than accumulate on a short axis
            np.minimum(llo[:, col - 1], llo[:, col], out=llo[:, col])
            np.maximum(lhi[:, col - 1], lhi[:, col], out=lhi[:, col])
            np.minimum(rlo[:, m + 1 - col], rlo[:, m - col], out=rlo[:, m - col])
            np.maximum(rhi[:, m + 1 - col], rhi[:, m - col], out=rhi[:, m - col])
        # the cut after piece t is boundary bnd[:, t + 1] (t = 0 ... m - 1): a real one if it
        # starts a piece (distinct, inside the node)
        cut_at = bnd[:, 1:-1]
        ok = inner_keep[:, 1:]
        nl = cut_at - s[:, None]
        nr = e[:, None] - cut_at
        al = surface_area(llo[:, :-1], lhi[:, :-1])
        ar = surface_area(rlo[:, 1:], rhi[:, 1:])
        # the node's box is ``node_lo/hi`` (exact); normalise by the root area
        cost = np.where(ok, TRAVERSAL_COST + (al * nl + ar * nr)
                        / np.maximum(surface_area(node_lo[ko], node_hi[ko]), 1e-300)[:, None], np.inf)
        t = np.argmin(cost, axis=1)
        r = np.arange(ko.size)
        best = cost[r, t]
        split_o = (count[ko] > max_leaf) | (best < count[ko])
        split = np.zeros(k_n, bool)
        split[ko] = split_o
        kk = np.flatnonzero(split)
        left = np.full(k_n, -1, np.int64)
        left[kk] = base + k_n + 2 * np.arange(kk.size)
        right = np.where(left >= 0, left + 1, -1)
        for key, value in (("lo", node_lo), ("hi", node_hi), ("left", left), ("right", right),
                           ("start", start), ("count", count)):
            out[key].append(value)
        if not kk.size:
            break
        base += k_n
        so, to = np.flatnonzero(split_o), t[split_o]
        c = cut_at[so, to]
        child_lo = np.stack([llo[so, to], rlo[so, to + 1]], axis=1).reshape(-1, 3)
        child_hi = np.stack([lhi[so, to], rhi[so, to + 1]], axis=1).reshape(-1, 3)
        node_lo, node_hi = child_lo, child_hi
        ss = start[kk]
        start = np.stack([ss, c], axis=1).ravel()
        count = np.stack([c - ss, end[kk] - c], axis=1).ravel()
    tree = {key: np.concatenate(v) for key, v in out.items()}
    return BinaryTree(**tree, perm=perm, levels=len(out["left"]))


# ---------------------------------------------------------------------------------------------
# PLOC build (method="ploc"): bottom-up clustering in Morton order


PLOC_RADIUS = 8  # a cluster looks for its nearest neighbour among this many before and after it
PLOC_TOP = 4096  # clusters left when the rest of the tree is built top-down by binned SAH
_OFFSET_BITS = 5  # a pair id is i * 2**5 + (offset - 1): radius <= 32
_PAIR_HASH = np.uint32(0x9E3779B1)  # odd, so multiplying pair ids by it (mod 2**32) is a bijection
_PAIR_UNHASH = np.uint32(pow(0x9E3779B1, -1, 1 << 32))
MAX_PLOC_PRIMITIVES = 1 << (32 - _OFFSET_BITS)


def binary_ploc(lo, hi, *, max_leaf: int = 4, radius: int = PLOC_RADIUS,
                top: int = PLOC_TOP) -> BinaryTree:
    """Binary BVH over primitive boxes lo, hi [P, 3] by PLOC (Meister and Bittner, "Parallel
    Locally-Ordered Clustering for Bounding Volume Hierarchy Construction", IEEE TVCG 2018).

    The primitives, sorted once by the Morton code of their centroids (:func:`morton_codes`),
    are the first clusters. Every round, each cluster finds its nearest neighbour among the
    ``radius`` clusters before and after it in that order (:func:`_nearest`: the distance is
    the surface area of the union of the two boxes, computed in float32; ties go by a hash of
    the pair, so the order of all pairs is total and the smallest pair is always mutual);
    mutual nearest neighbours merge into a new node that takes the lower cluster's place, and
    the clusters are compacted (Morton order kept). Rounds continue until one cluster is left
    (or ``top`` clusters: then :func:`binary_sah` builds the rest of the tree over their boxes).

    Leaves: every node's best subtree cost is computed when it is made (children are made
    first): a leaf's cost is area * primitives, a split's :data:`TRAVERSAL_COST` * area plus its
    children's best costs; a subtree of at most ``max_leaf`` primitives becomes one leaf when
    that is no dearer than splitting it. Nodes are numbered root first, every node before its
    children (reverse order of making, not breadth-first); ``perm`` is in leaf order (left
    subtree first). Node boxes are exact unions of the input boxes (min / max in the input
    dtype). Deterministic: a pure function of the input.
    """
    lo, hi = np.asarray(lo), np.asarray(hi)
    p = lo.shape[0]
    if p == 0:
        z, e = np.zeros((0, 3)), np.zeros(0, np.int64)
        return BinaryTree(z, z, e, e, e, e, np.zeros(0, np.int64), 0)
    if p > MAX_PLOC_PRIMITIVES:
        raise ValueError(f"binary_ploc takes at most {MAX_PLOC_PRIMITIVES} primitives, got {p}")
    if not 1 <= radius <= 1 << _OFFSET_BITS:
        raise ValueError(f"radius={radius} is outside 1...{1 << _OFFSET_BITS}")
    order = np.argsort(morton_codes(lo, hi), kind="stable").astype(np.int64)
    slo, shi = lo[order], hi[order]
    clo, chi = np.ascontiguousarray(slo.T), np.ascontiguousarray(shi.T)  # clusters [3, C]
    node = np.arange(p, dtype=np.int64)  # the node each cluster stands for
    cnt = np.ones(p, np.int64)  # its primitives
    cost = surface_area(slo, shi)  # its subtree's best SAH cost (absolute areas)
    rounds = []
    while node.size > max(1, top):
        if clo.dtype == np.float32:
            nn = _nearest(clo, chi, radius)
        else:
            nn = _nearest(clo.astype(np.float32), chi.astype(np.float32), radius)
        i = np.arange(node.size)
        mutual = nn[nn] == i
        a = np.flatnonzero(mutual & (nn > i))
        b = nn[a]
        # (np.take and np.compress: several times faster than fancy and boolean indexing here)
        nlo = np.minimum(np.take(clo, a, axis=1), np.take(clo, b, axis=1))
        nhi = np.maximum(np.take(chi, a, axis=1), np.take(chi, b, axis=1))
        ca, cb = cnt[a], cnt[b]
        leaf, best = _leaf_or_split(nlo.T, nhi.T, ca, cb, cost[a], cost[b], max_leaf)
        rounds.append((node[a], node[b], nlo.T, nhi.T, ca, ca + cb, leaf))
        for axis in range(3):
            clo[axis, a], chi[axis, a] = nlo[axis], nhi[axis]
        cnt[a] = ca + cb
        cost[a] = best
        node[a] = p + sum(r[0].size for r in rounds[:-1]) + np.arange(a.size)
        keep = ~(mutual & (nn < i))
        clo, chi = np.compress(keep, clo, axis=1), np.compress(keep, chi, axis=1)
        node, cnt, cost = node[keep], cnt[keep], cost[keep]
    if node.size > 1:
        rounds += _sah_top(clo, chi, node, cnt, cost, p + sum(r[0].size for r in rounds), max_leaf)
    return _from_rounds(slo, shi, order, rounds)


def _leaf_or_split(lo, hi, cnt_l, cnt_r, cost_l, cost_r, max_leaf):
    """Of new nodes with boxes lo, hi [K, 3] over children of cnt_l, cnt_r primitives whose
    subtrees cost cost_l, cost_r at best: whether each is best as one leaf [K], and its best
    cost [K] (see :func:`binary_ploc`)."""
    area = surface_area(lo, hi)
    c = cnt_l + cnt_r
    split = TRAVERSAL_COST * area + cost_l + cost_r
    leaf = (c <= max_leaf) & (area * c <= split)
    return leaf, np.where(leaf, area * c, split)


def _sah_top(clo, chi, node, cnt, cost, first_id, max_leaf):
    """Rounds (as in :func:`binary_ploc`) of the binary nodes that :func:`binary_sah` builds over
    the clusters clo, chi [3, C] (nodes ``node``, primitives ``cnt``, best costs ``cost``), one
    round per level of its tree, deepest first; their ids start at ``first_id``."""
    tree = binary_sah(clo.T.astype(np.float64), chi.T.astype(np.float64), max_leaf=1)
    t_n = tree.num_nodes
    levels, frontier = [], np.zeros(1, np.int64)
    while frontier.size:
        frontier = frontier[tree.left[frontier] >= 0]
        if frontier.size:
            levels.append(frontier)
            frontier = np.stack([tree.left[frontier], tree.right[frontier]], axis=1).ravel()
    gid = np.full(t_n, -1, np.int64)
    tcnt = np.zeros(t_n, np.int64)
    tcost = np.zeros(t_n)
    leaves = np.flatnonzero(tree.left < 0)
    cl = tree.perm[tree.start[leaves]]  # the cluster of each leaf (max_leaf=1)
    gid[leaves], tcnt[leaves], tcost[leaves] = node[cl], cnt[cl], cost[cl]
    rounds, nxt = [], first_id
    for n in levels[::-1]:
        l, r = tree.left[n], tree.right[n]
        leaf, best = _leaf_or_split(tree.lo[n], tree.hi[n], tcnt[l], tcnt[r], tcost[l], tcost[r],
                                    max_leaf)
        rounds.append((gid[l], gid[r], tree.lo[n], tree.hi[n], tcnt[l], tcnt[l] + tcnt[r], leaf))
        gid[n] = nxt + np.arange(n.size)
        tcnt[n], tcost[n] = tcnt[l] + tcnt[r], best
        nxt += n.size
    return rounds


def _from_rounds(slo, shi, order, rounds):
    """The :class:`BinaryTree` of :func:`binary_ploc`'s merge ``rounds``: per round the new
    nodes' (left, right, lo, hi, primitives of left, primitives, best as one leaf); node ids
    0 ... P-1 are the primitives in Morton order ``order``, then the rounds' nodes in turn.
    The tree's nodes are the reachable ones (not below a leaf) in reverse order of id: the
    root first, every node before its children."""
    p = order.size
    if not rounds:  # a single primitive
        return BinaryTree(slo[:1].astype(np.float64), shi[:1].astype(np.float64),
                          np.full(1, -1, np.int64), np.full(1, -1, np.int64), np.zeros(1, np.int64),
                          np.ones(1, np.int64), order, 1)
    left, right, nlo, nhi, lcnt, ncnt, leaf = (np.concatenate(x) for x in zip(*rounds))
    ends = p + np.cumsum([r[0].size for r in rounds])
    # top-down, one round at a time (a node's children are made in earlier rounds), as one
    # int64 per node: start of its primitives << 32 | depth << 1 | 1 if below a leaf
    state = np.zeros(2 * p - 1, np.int64)
    for r0, r1 in zip(np.concatenate(([p], ends[:-1]))[::-1], ends[::-1]):
        rows = slice(r0 - p, r1 - p)
        s = (state[r0:r1] | leaf[rows]) + 2
        state[left[rows]] = s
        state[right[rows]] = s + (lcnt[rows] << 32)
    start = state >> 32
    perm = np.empty(p, np.int64)
    perm[start[:p]] = order
    kept = np.flatnonzero((state & 1) == 0)[::-1]
    rank = np.empty(2 * p - 1, np.int64)
    rank[kept] = np.arange(kept.size)
    inner = kept[kept >= p] - p  # rows of the kept merged nodes, the last ones first
    n_in = inner.size  # kept = these merged nodes, then the kept primitives
    box_lo = np.concatenate([np.take(nlo, inner, axis=0), np.take(slo, kept[n_in:], axis=0)])
    box_hi = np.concatenate([np.take(nhi, inner, axis=0), np.take(shi, kept[n_in:], axis=0)])
    split = ~leaf[inner]
    nl = np.full(kept.size, -1, np.int64)
    nr = np.full(kept.size, -1, np.int64)
    nl[:n_in][split] = rank[left[inner[split]]]
    nr[:n_in][split] = rank[right[inner[split]]]
    count = np.concatenate([ncnt[inner], np.ones(kept.size - n_in, np.int64)])
    levels = int(((state[kept] & 0xFFFFFFFF) >> 1).max()) + 1
    return BinaryTree(box_lo.astype(np.float64), box_hi.astype(np.float64), nl, nr, start[kept],
                      count, perm, levels)


def _nearest(lo, hi, radius):
    """Nearest neighbour [C] of every cluster among the ``radius`` clusters before and after it;
    boxes lo, hi [3, C] float32 (C >= 2). The distance of clusters i < i + j is the surface area
    of the union of their boxes (half of it, in float32); pairs of equal distance are ordered
    by a hash of the pair id i * 32 + j - 1. Distance and hash are one uint64 key per pair
    (distance bits high, hash low: written as the two uint32 halves of each key), so the
    nearest neighbour is a minimum of keys: for offset j, the key of (i, i + j) is a candidate
    of i (forward) and of i + j (backward)."""
    c = lo.shape[1]
    best = np.full(c, np.iinfo(np.uint64).max, np.uint64)
    ext, tmp = np.empty((3, c), np.float32), np.empty((3, c), np.float32)
    s = np.empty(c, np.float32)
    halves = np.empty((c, 2), np.uint32)  # each row one uint64 key
    keys = halves.view(np.uint64)[:, 0]
    high, low = (1, 0) if sys.byteorder == "little" else (0, 1)
    area = halves[:, high].view(np.float32)  # a >= 0: its bits order like the value
    hashed = halves[:, low]
    h0 = (np.arange(c, dtype=np.uint32) << np.uint32(_OFFSET_BITS)) * _PAIR_HASH
    for j in range(1, min(radius, c - 1) + 1):
        n = c - j
        e, t, a, ss, k = ext[:, :n], tmp[:, :n], area[:n], s[:n], keys[:n]
        np.maximum(hi[:, j:], hi[:, :n], out=e)
        np.minimum(lo[:, j:], lo[:, :n], out=t)
        np.subtract(e, t, out=e)
        np.multiply(e[0], e[1], out=a)  # xy + (x + y) z
        np.add(e[0], e[1], out=ss)
        np.multiply(ss, e[2], out=ss)
        np.add(a, ss, out=a)
        np.add(h0[:n], np.uint32((j - 1) * int(_PAIR_HASH) % (1 << 32)), out=hashed[:n])
        np.minimum(best[:n], k, out=best[:n])
        np.minimum(best[j:], k, out=best[j:])
    pid = (best & np.uint64(0xFFFFFFFF)).astype(np.uint32) * _PAIR_UNHASH
    low_id = (pid >> np.uint32(_OFFSET_BITS)).astype(np.int64)
    off = (pid & np.uint32((1 << _OFFSET_BITS) - 1)).astype(np.int64) + 1
    i = np.arange(c)
    return np.where(low_id == i, i + off, low_id)


def _node_boxes(lo, hi, tree, levels):
    """Exact node boxes [B, 3]: leaves from their primitives' boxes lo, hi [P, 3] (in perm
    order), interior nodes as unions of their children, one level at a time bottom-up
    (``levels``: nodes per level, breadth-first)."""
    b_n = tree["left"].size
    box_lo, box_hi = np.empty((b_n, 3)), np.empty((b_n, 3))
    leaf = np.flatnonzero(tree["left"] < 0)
    leaf = leaf[np.argsort(tree["start"][leaf], kind="stable")]  # leaves tile 0 ... P-1
    box_lo[leaf] = np.minimum.reduceat(lo, tree["start"][leaf])
    box_hi[leaf] = np.maximum.reduceat(hi, tree["start"][leaf])
    ends = np.cumsum(levels)
    for first, last in zip(ends[::-1] - np.asarray(levels)[::-1], ends[::-1]):
        n = np.arange(first, last)
        n = n[tree["left"][n] >= 0]
        box_lo[n] = np.minimum(box_lo[tree["left"][n]], box_lo[tree["right"][n]])
        box_hi[n] = np.maximum(box_hi[tree["left"][n]], box_hi[tree["right"][n]])
    return box_lo, box_hi


def _split_level(items, geom, counts, max_leaf, bins):
    """Decide and perform the splits of one level's open nodes.

    ``items`` [n] primitive ids and ``geom`` [9, n] their normalised lo, -hi, centroid, grouped
    by node; ``counts`` [S] items per node. Returns split [S] (False: the node is a leaf),
    n_left [S] (items going to the left child) and items, geom with every split node's items
    partitioned, left ones first (stable). Runs of whole nodes of about :data:`SPLIT_CHUNK` items are
    handled one at a time so that the working arrays stay in cache (about 1.5x faster at 1M
    triangles); nodes are independent, so the result does not depend on the chunking beyond
    the rounding in :func:`_running_area`.
    """
    chunk = SPLIT_CHUNK  # read at each call: the tests vary it
    ends = np.cumsum(counts)
    cuts = np.searchsorted(ends, np.arange(chunk, ends[-1], chunk), side="left") + 1
    cuts = np.unique(np.concatenate(([0], cuts[cuts < counts.size], [counts.size])))
    parts = []
    for s0, s1 in zip(cuts[:-1], cuts[1:]):
        i0, i1 = (ends[s0 - 1] if s0 else 0), ends[s1 - 1]
        parts.append(_split_nodes(items[i0:i1], geom[:, i0:i1], counts[s0:s1], max_leaf, bins))
    split, n_left, items, geom = zip(*parts)
    return (np.concatenate(split), np.concatenate(n_left), np.concatenate(items),
            np.concatenate(geom, axis=1))


def _split_nodes(items, geom, counts, max_leaf, bins):
    """:func:`_split_level` for one run of whole nodes."""
    s_n = counts.size
    offs = np.concatenate(([0], np.cumsum(counts)[:-1]))  # first item of each node
    local = np.arange(items.size) - np.repeat(offs, counts)  # rank of each item in its node
    ilo, neg_hi, icen = geom[:3], geom[3:6], geom[6:]
    area = surface_area(np.minimum.reduceat(ilo, offs, axis=1).T,
                        -np.minimum.reduceat(neg_hi, offs, axis=1).T)
    clo = np.minimum.reduceat(icen, offs, axis=1)
    chi = np.maximum.reduceat(icen, offs, axis=1)
    axis, plane, cost, bin_ = _best_splits(ilo, neg_hi, icen, clo, chi, counts, bins)
    leaf = (counts == 1) | ((counts <= max_leaf) & (counts * area <= TRAVERSAL_COST * area + cost))
    split = ~leaf
    middle = split & ~np.isfinite(cost)  # coincident centroids: split by position

    # stable partition of each split node: left-going items first
    goes_left = bin_[np.repeat(axis, counts), np.arange(items.size)] <= np.repeat(plane, counts)
    goes_left = np.where(np.repeat(middle, counts), local < np.repeat(counts // 2, counts),
                         goes_left)
    goes_left &= np.repeat(split, counts)
    n_left = np.add.reduceat(goes_left.astype(np.int64), offs)
    lcum = np.cumsum(goes_left) - goes_left  # lefts before each item (in the run)
    lefts_before = lcum - np.repeat(lcum[offs], counts)  # ... within its node
    rights_before = local - lefts_before
    dest = np.where(goes_left, lefts_before, np.repeat(n_left, counts) + rights_before)
    dest += np.repeat(offs, counts)  # leaves: n_left = 0, nothing goes left, dest = own place
    items_new, geom_new = np.empty_like(items), np.empty_like(geom)
    items_new[dest], geom_new[:, dest] = items, geom
    return split, n_left, items_new, geom_new


def _best_splits(ilo, neg_hi, icen, clo, chi, counts, bins):
    """Best binned SAH split of every open node, in O(items) numpy work.

    Items (grouped by node): boxes as ilo, neg_hi = -hi [3, n], centroids icen [3, n]. Nodes:
    centroid bounds clo, chi [3, S], primitive counts [S]. A node of ``c`` primitives gets
    ``min(bins, c)`` equal-width bins per axis; the bins of all nodes lie end to end in flat
    arrays [3, T].
    Returns axis [S], plane [S] (items in bins <= plane go left), the cost [S] = sum over both
    sides of surface area * primitives (+inf where no plane separates the centroids; ties go to
    the lowest axis, then the lowest plane), and the bin of every item on every axis [3, n].
    Coordinates are normalised to the root box, within [-1, 1].
    """
    s_n = counts.size
    nbin = np.minimum(bins, counts)
    boff = np.concatenate(([0], np.cumsum(nbin)[:-1]))  # first bin of each node
    bseg = np.repeat(np.arange(s_n), nbin)  # node of each bin
    t_n = bseg.size
    bpos = np.arange(t_n) - boff[bseg]  # bin within its node

    ext = chi - clo
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(ext > 0, nbin / np.where(ext > 0, ext, 1.0), 0.0)
    b = (icen - np.repeat(clo, counts, axis=1)) * np.repeat(scale, counts, axis=1)
    b = np.minimum(np.maximum(b.astype(np.int64), 0), np.repeat(nbin - 1, counts))  # [3, n]

    # per split axis a and flat bin t: primitive count, and box as 6 minima (lo, -hi)
    cnt = np.empty((3, t_n), np.int64)
    box = np.full((6, 3, t_n), np.inf)
    first_bin = np.repeat(boff, counts)
    for a in range(3):
        key = first_bin + b[a]
        cnt[a] = np.bincount(key, minlength=t_n)
        for c in range(3):
            np.minimum.at(box[c, a], key, ilo[c])
            np.minimum.at(box[3 + c, a], key, neg_hi[c])

    cs = np.cumsum(cnt, axis=1)
    n_l = cs - (cs[:, boff] - cnt[:, boff])[:, bseg]  # primitives in bins <= this one
    n_r = counts[bseg] - n_l  # ... in the bins after it
    a_l = _running_area(box, bseg, +1, SPAN)
    a_r = _running_area(box[..., ::-1], bseg[::-1], -1, SPAN)[:, ::-1]
    a_r = np.concatenate((a_r[:, 1:], np.zeros((3, 1))), axis=1)  # the bins after this one
    ok = (bpos < nbin[bseg] - 1) & (n_l > 0) & (n_r > 0)
    cost = np.where(ok, a_l * n_l + a_r * n_r, np.inf)  # [3, T]

    per_axis = np.minimum.reduceat(cost, boff, axis=1)  # [3, S]
    axis = np.argmin(per_axis, axis=0)
    best = per_axis[axis, np.arange(s_n)]
    first = np.where(cost[axis[bseg], np.arange(t_n)] == best[bseg], bpos, bins)
    plane = np.minimum.reduceat(first, boff)
    return axis, plane, best, b


def _running_area(box, seg, direction, span):
    """Surface area [3, T] of the running union of bin boxes along T, restarting at every node.

    ``box`` [6, 3, T]: bin boxes as 6 minima (lo xyz, -hi xyz) per split axis and flat bin;
    ``seg`` [T]: the node of each bin, ascending if direction=+1 (left sweep), descending if -1
    (a right sweep, on reversed arrays). np.minimum.accumulate does not restart, so every
    node's run is first shifted below all earlier ones by a multiple of ``span``, which must
    exceed the spread of the finite coordinates. Entries before the first non-empty bin of
    their node come out wrong (they see an earlier node); callers only use entries with
    primitives at or before them. The rounding of the shift is far below what the SAH needs.
    """
    s_n = int(seg.max()) + 1 if seg.size else 1
    shift = span * (seg if direction > 0 else s_n - 1 - seg).astype(np.float64)  # [T]
    m = np.subtract(box, shift)
    np.minimum.accumulate(m, axis=2, out=m)
    d = np.add(m[3:], m[:3])
    d += 2.0 * shift
    np.negative(d, out=d)
    np.maximum(d, 0.0, out=d)  # hi - lo [3 coordinates, 3, T]
    return 2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])


# ---------------------------------------------------------------------------------------------
# collapse to N-wide


@dataclasses.dataclass(frozen=True)
class WideTree:
    """An N-wide tree in the slot layout of :mod:`trail.bvh`, boxes still float64.

    ``lo``, ``hi`` [M, N, 3] float64; ``kind``, ``index``, ``count`` [M, N] (LEAF ``index`` is
    the first row of ``binary.perm``); ``depth``: levels of interior nodes.
    """

    lo: np.ndarray
    hi: np.ndarray
    kind: np.ndarray
    index: np.ndarray
    count: np.ndarray
    depth: int


def collapse(binary: BinaryTree, width: int, *, compiled: bool = True) -> WideTree:
    """Collapse a binary tree into a ``width``-wide tree (greedy, by surface area).

    Each wide node stands for one binary interior node and starts with its two children; while
    it has a free slot and an interior child, the interior child of largest surface area
    (lowest slot on ties) is replaced by its left child and its right child takes the next free
    slot. The remaining interior children become the next level of wide nodes, numbered in
    breadth-first order (children follow parents). A binary tree that is a single leaf becomes a
    root holding that leaf in slot 0; an empty one an all-EMPTY root.

    ``compiled``: expand the wide nodes one after another in compiled code
    (:func:`trail.build_kernels.collapse`); ``False``: a level of them at a time as numpy arrays,
    the reference it equals field for field (``tests/test_build_kernels.py``).
    """
    width = _check_width(width)
    if binary.num_nodes == 0:
        return WideTree(np.full((1, width, 3), np.inf), np.full((1, width, 3), -np.inf),
                        np.zeros((1, width), np.int8), np.zeros((1, width), np.int64),
                        np.zeros((1, width), np.int64), 1)
    interior = binary.left >= 0
    # the area of every binary interior node, -inf for a leaf: what the expansion compares
    if compiled and interior[0]:
        from . import build_kernels

        open_area = build_kernels.open_area(binary.left, binary.lo, binary.hi)
        lo, hi, kind, index, count, depth = build_kernels.collapse(
            binary.left, binary.right, binary.start, binary.count, open_area, binary.lo,
            binary.hi, width)
        return WideTree(lo, hi, kind, index, count, int(depth))
    open_area = np.where(interior, surface_area(binary.lo, binary.hi), -np.inf)
    if interior[0]:
        slots = _expand(binary, open_area, np.zeros(1, np.int64), width)
    else:  # a single leaf
        slots = np.full((1, width), -1, np.int64)
        slots[0, 0] = 0
    levels = []
    while True:
        levels.append(slots)
        parents = slots[(slots >= 0) & interior[np.maximum(slots, 0)]]  # row-major
        if not parents.size:
            break
        slots = _expand(binary, open_area, parents, width)
    # wide node ids are breadth-first, children in slot order: the i-th NODE slot of all
    # levels in row-major order points at wide node i + 1
    slots = np.concatenate(levels)
    used = slots >= 0
    ids = slots[used]
    inner = interior[ids]
    kind = np.zeros(slots.shape, np.int8)
    kind[used] = np.where(inner, NODE, LEAF)
    index = np.zeros(slots.shape, np.int64)
    index[used] = np.where(inner, np.cumsum(inner), binary.start[ids])
    count = np.zeros(slots.shape, np.int64)
    count[used] = np.where(inner, 0, binary.count[ids])
    lo = np.full(slots.shape + (3,), np.inf)
    hi = np.full(slots.shape + (3,), -np.inf)
    at = np.flatnonzero(used)  # np.take and flat rows: several times faster than lo[used] = ...
    lo.reshape(-1, 3)[at] = np.take(binary.lo, ids, axis=0)
    hi.reshape(-1, 3)[at] = np.take(binary.hi, ids, axis=0)
    return WideTree(lo, hi, kind, index, count, depth=len(levels))


def _expand(binary: BinaryTree, open_area, parents, width):
    """Child slots [K, width] (binary node ids, -1 free) of the wide nodes standing for the
    binary interior nodes ``parents`` [K], by greedy expansion (see :func:`collapse`);
    ``open_area`` [B] is the surface area of every binary interior node, -inf for leaves."""
    left, right = binary.left, binary.right
    k_n = parents.size
    slots = np.full((k_n, width), -1, np.int64)
    area = np.full((k_n, width), -np.inf)  # open_area of each slot's node
    slots[:, 0], slots[:, 1] = left[parents], right[parents]
    area[:, 0], area[:, 1] = open_area[slots[:, 0]], open_area[slots[:, 1]]
    used = np.full(k_n, 2, np.int64)
    rows = np.arange(k_n)  # the wide nodes that may still expand
    for _ in range(width - 2):
        j = np.argmax(area[rows], axis=1)  # the first of the largest: lowest slot on ties
        go = area[rows, j] > -np.inf
        rows, j = rows[go], j[go]
        if not rows.size:
            break
        c = slots[rows, j]
        u = used[rows]
        slots[rows, j], slots[rows, u] = left[c], right[c]
        area[rows, j], area[rows, u] = open_area[left[c]], open_area[right[c]]
        used[rows] += 1
    return slots


# ---------------------------------------------------------------------------------------------
# public builders


METHODS = ("sah", "morton", "ploc")


def build(vertices, faces, width: int = 6, *, max_leaf: int = 4, bins: int = 16,
          dtype=np.float32, check: bool = True, method: str = "sah",
          compiled: bool = True) -> BVH:
    """Build a ``width``-wide BVH over a triangle mesh.

    ``vertices`` [V, 3] real, finite; ``faces`` [F, 3] integer indices into ``vertices``. The
    BVH holds the F triangles ``vertices[faces]`` rounded to ``dtype`` (float32 or float64), in
    leaf order, with ``prim`` = face id. Leaves hold 1 ... ``max_leaf`` (<= 16) triangles; the
    binary SAH build uses ``bins`` centroid bins per axis (see :func:`binary_sah`,
    :func:`collapse`). With ``check`` the result is validated (:func:`trail.bvh.validate`).

    ``method``: ``"sah"`` (the default: :func:`binary_sah`), ``"morton"``
    (:func:`binary_morton`: splits only at Morton-order positions, a higher SAH cost; ``bins``
    is not used) or ``"ploc"`` (:func:`binary_ploc`: bottom-up clustering, faster on large
    meshes, an SAH cost within a few percent of ``"sah"``; a tree too deep for the restart
    trail, or over :data:`MAX_PLOC_PRIMITIVES` triangles, is built by :func:`binary_sah`
    instead). All are deterministic and give valid trees.

    ``compiled=False``: the numpy loops (triangle gather, :func:`binary_sah`, :func:`collapse`)
    instead of the compiled ones of :mod:`trail.build_kernels`: the reference, the same BVH.

    Raises ValueError naming the bad argument, or the tree depth and the restart trail's limit
    :func:`trail.bvh.max_depth` when the tree is too deep.
    """
    width = _check_width(width)
    max_leaf = _check_int("max_leaf", max_leaf, 1, MAX_LEAF)
    bins = _check_int("bins", bins, 2, MAX_BINS)
    dtype = _check_dtype(dtype)
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method={method!r} is not one of {', '.join(map(repr, METHODS))}")
    v = _check_vertices(vertices, dtype)
    f = _check_faces(faces, v.shape[0])
    if compiled:
        from . import build_kernels  # here, not at the top: numba loads with the first build

        tri, lo, hi = build_kernels.triangles(v, f)  # v[f] [F, 3, 3], its boxes: exact in dtype
    else:
        tri = v[f]
        lo, hi = tri.min(axis=1), tri.max(axis=1)
    _check_range(lo, hi, dtype, compiled)
    if method == "morton":
        binary = binary_morton(lo, hi, max_leaf=max_leaf)
    elif method == "ploc" and f.shape[0] <= MAX_PLOC_PRIMITIVES:
        binary = binary_ploc(lo, hi, max_leaf=max_leaf)
    else:
        binary = None
    wide = None if binary is None else collapse(binary, width, compiled=compiled)
    if method != "morton" and (wide is None or wide.depth > max_depth(width)):
        # "sah", or a PLOC tree too deep for the restart trail: the binned SAH instead
        binary = binary_sah(lo, hi, max_leaf=max_leaf, bins=bins, compiled=compiled)
        wide = collapse(binary, width, compiled=compiled)
    check_depth(wide.depth, width)
    lo, hi = round_outward(wide.lo, wide.hi, dtype)
    # np.take: several times faster than tri[binary.perm] on [F, 3, 3]
    return from_arrays(lo, hi, wide.kind, wide.index, wide.count,
                       np.take(tri, binary.perm, axis=0), binary.perm, width=width, check=check)


def build_from_triangles(triangles, width: int = 6, **kw) -> BVH:
    """:func:`build` over a triangle soup ``triangles`` [P, 3, 3] (prim = row in ``triangles``);
    keyword arguments as for :func:`build`."""
    t = np.asarray(triangles)
    if t.ndim != 3 or t.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape [P, 3, 3], got shape {t.shape}")
    faces = np.arange(3 * t.shape[0], dtype=np.int64).reshape(-1, 3)
    return build(t.reshape(-1, 3), faces, width, **kw)


def check_depth(depth: int, width: int) -> None:
    """Raise ValueError if a tree of ``depth`` interior levels is too deep for the restart trail
    of a ``width``-wide BVH."""
    limit = max_depth(width)
    if depth > limit:
        raise ValueError(f"tree depth {depth} exceeds the limit max_depth({width})={limit} "
                         f"levels that the restart trail of a width-{width} BVH can encode")


# ---------------------------------------------------------------------------------------------
# argument checks (shared with trail.topology)


def _check_int(name, value, low, high):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}={value!r} must be an integer in {low}...{high}")
    if not low <= value <= high:
        raise ValueError(f"{name}={value} is outside {low}...{high}")
    return int(value)


def _check_width(width):
    return _check_int("width", width, MIN_WIDTH, MAX_WIDTH)


def _check_dtype(dtype):
    try:
        d = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype={dtype!r} is not float32 or float64") from None
    if d not in (np.float32, np.float64):
        raise ValueError(f"dtype={d} is not float32 or float64")
    return d.type


def _check_real(name, a):
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must hold real numbers, got dtype={a.dtype}")


def _check_vertices(vertices, dtype):
    """vertices [V, 3] -> dtype array, finite after rounding."""
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape [V, 3], got shape {v.shape}")
    _check_real("vertices", v)
    with np.errstate(over="ignore"):
        v = v.astype(dtype)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"vertices[{i}]={np.asarray(vertices)[i].tolist()} is not finite "
                         f"as {np.dtype(dtype).name}")
    return v


def _scene_bounds(lo, hi, compiled=True):
    """The box around boxes lo, hi [P, 3] (P >= 1): float64 [3], [3] (exact)."""
    if compiled:
        from . import build_kernels

        return build_kernels.scene_bounds(lo, hi)
    return lo.min(axis=0).astype(np.float64), hi.max(axis=0).astype(np.float64)


def _check_range(lo, hi, dtype, compiled=True):
    """Raise ValueError for a float32 scene (triangle boxes ``lo``, ``hi`` [F, 3]) outside
    :data:`FLOAT32_RANGE`, where traversal would miss hits silently (products under- or
    overflow) rather than fail. A scene of extent 0 (every vertex one point: nothing can be hit)
    is allowed."""
    if np.dtype(dtype) != np.float32 or not lo.size:
        return
    low, high = _scene_bounds(lo, hi, compiled)
    extent = float((high - low).max())
    big = float(np.maximum(-low, high).max())
    small_ok, big_ok = extent == 0 or extent >= FLOAT32_RANGE[0], big <= FLOAT32_RANGE[1]
    if not (small_ok and big_ok):
        what = (f"its extent {extent:.3g} is below {FLOAT32_RANGE[0]:g}" if not small_ok else
                f"a coordinate of magnitude {big:.3g} exceeds {FLOAT32_RANGE[1]:g}")
        raise ValueError(f"the scene is outside the range where float32 traversal finds its hits: "
                         f"{what}, where the triangle test's float32 products underflow or overflow "
                         f"and hits would be missed. Rescale (and recentre) the vertices, or build "
                         f"with dtype=np.float64 (needs jax_enable_x64)")


def _check_faces(faces, n_vertices):
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape [F, 3], got shape {f.shape}")
    if f.dtype.kind not in "iu":
        raise ValueError(f"faces must hold integers, got dtype={f.dtype}")
    f = f.astype(np.int64)
    bad = (f < 0) | (f >= n_vertices)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ValueError(f"faces[{i}, {j}]={f[i, j]} is outside 0...{n_vertices - 1} "
                         f"({n_vertices} vertices)")
    return f
