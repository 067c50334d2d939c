"""The build's compiled loops (numba), each giving its numpy reference's result.

* :func:`levels`: the level loop of :func:`trail.build.binary_sah`, node by node within a level
  instead of as numpy arrays over all of a level's nodes (``binary_sah(..., compiled=False)``
  is the reference);
* :func:`node_boxes`: its exact node boxes (:func:`trail.build._node_boxes`);
* :func:`collapse`: :func:`trail.build.collapse` one wide node at a time (``compiled=False``:
  a level at a time);
* :func:`triangles`: ``v[f]`` and the triangles' boxes in one pass;
* :func:`scene_bounds`, :func:`open_area`: the scene's box and the binary nodes' areas, as the
  numpy expressions compute them.

:func:`levels` is not a different builder: it performs the numpy path's floating-point
operations in the same order, so its tree equals the numpy path's, field for field
(``tests/test_build_kernels.py`` holds it to that on the shared meshes and on generated
triangle soups, degenerate ones included; where -0.0 and +0.0 tie for a box's minimum either
may be kept, as numpy's own reductions do not fix which). In particular:

* bins: ``nbin = min(bins, count)`` per node, ``scale = nbin / (chi - clo)`` (0 for a flat axis),
  bin = ``int64((centroid - clo) * scale)`` clamped to ``0 ... nbin - 1``;
* the swept areas are those of :func:`trail.build._running_area`, shift included: the numpy
  path runs the running minima of all of a chunk's nodes as one array, each node's bins shifted
  by ``SPAN * j`` (left sweep) or ``SPAN * (nodes - 1 - j)`` (right sweep) for its index ``j``
  within the chunk (``trail.build.SPLIT_CHUNK`` items, whole nodes), and those shifts round.
  The kernel applies the same shift to each node's own running minimum, which gives the same
  bits: rounding is monotone, so the minimum of shifted values is the shifted minimum, and the
  other nodes' entries in the numpy run never win (their shifted coordinates lie at least
  ``SPAN - 2`` away);
* only the planes at non-empty bins are costed: the numpy path's cost is the same at a
  non-empty bin and at the empty bins after it (the same items on either side), and the first
  plane of least cost, which it picks, is always such a bin;
* ties: the lowest axis, then the lowest plane; the leaf test, the middle split of coincident
  centroids and the stable partition are those of :func:`trail.build._split_nodes`.

Where the time goes (1.3M triangles, one core): about 40 ns per item and level. Binning is about
half of it (three axes: a count and six minima each; 20 ns an item on its own), the partition
(six float64 and an int32 id moved) about a quarter, and the per-node work (clearing the bins,
the sweeps, the costs) the rest: the nodes of at most 4 items hold 8% of the item-levels and
take 14% of the time. A second set of bins for odd rows (half as many chained updates) and
LLVM's SLP vectorizer (``NUMBA_SLP_VECTORIZE=1``) gave nothing measurable. Compiled on first
use and cached on disk beside this file (numba ``cache=True``): about 7 s the first time, then
a fraction of a second per process.
"""

from __future__ import annotations

import numba
import numpy as np

from .bvh import LEAF, NODE


@numba.njit(cache=True, nogil=True, error_model="numpy")
def geometry(lo, hi, mid, half):  # pragma: no cover - compiled
    """[P, 6] normalised box lo and -hi of every primitive: the numpy path's ``(lo - mid) /
    half`` and ``(mid - hi) / half``, element by element (the same operations, so the same
    bits). Its centroids ``0.5 * (lo' - (-hi)')`` are recomputed where they are read
    (:func:`_centroid`), the numpy path's operation again."""
    p = lo.shape[0]
    g = np.empty((p, 6))
    for r in range(p):
        for a in range(3):
            g[r, a] = (np.float64(lo[r, a]) - mid[a]) / half
            g[r, 3 + a] = (mid[a] - np.float64(hi[r, a])) / half
    return g


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _centroid(g, r, a):  # pragma: no cover - compiled
    return 0.5 * (g[r, a] - g[r, 3 + a])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _bounds(g, first, last, out):  # pragma: no cover - compiled
    """out[12]: the minima of columns 0 ... 5 of g and of the centroids, then the centroids'
    maxima, over rows first ... last - 1."""
    for k in range(9):
        out[k] = np.inf
    for k in range(9, 12):
        out[k] = -np.inf
    for r in range(first, last):
        for k in range(6):
            out[k] = min(out[k], g[r, k])
        for k in range(3):
            x = _centroid(g, r, k)
            out[6 + k] = min(out[6 + k], x)
            out[9 + k] = max(out[9 + k], x)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _area(e0, e1, e2):  # pragma: no cover - compiled
    return 2.0 * (e0 * e1 + e1 * e2 + e2 * e0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _swept(m, s):  # pragma: no cover - compiled
    """The area of trail.build._running_area from the running minima m[6] of one node, shifted
    by s as there: (m - s) per coordinate, hi - lo = -((m_hi - s) + (m_lo - s) + 2 s)."""
    e0 = max(-((m[3] - s) + (m[0] - s) + 2.0 * s), 0.0)
    e1 = max(-((m[4] - s) + (m[1] - s) + 2.0 * s), 0.0)
    e2 = max(-((m[5] - s) + (m[2] - s) + 2.0 * s), 0.0)
    return _area(e0, e1, e2)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _clear_bins(cnt, box, nbin):  # pragma: no cover - compiled
    for a in range(3):
        for t in range(nbin):
            cnt[a, t] = 0
            for k in range(6):
                box[a, t, k] = np.inf


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _bin_item(g, r, c0, c1, c2, s0, s1, s2, top, cnt, box):  # pragma: no cover - compiled
    """Row r of g into its bin on each axis: the count, and the minima of its 6 columns."""
    b0 = min(max(np.int64((_centroid(g, r, 0) - c0) * s0), 0), top)
    b1 = min(max(np.int64((_centroid(g, r, 1) - c1) * s1), 0), top)
    b2 = min(max(np.int64((_centroid(g, r, 2) - c2) * s2), 0), top)
    cnt[0, b0] += 1
    cnt[1, b1] += 1
    cnt[2, b2] += 1
    for k in range(6):
        x = g[r, k]
        box[0, b0, k] = min(box[0, b0, k], x)
        box[1, b1, k] = min(box[1, b1, k], x)
        box[2, b2, k] = min(box[2, b2, k], x)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def levels(geom, max_leaf, bins, span, chunk):  # pragma: no cover - compiled
    """Split every open node level by level, breadth-first, as :func:`trail.build.binary_sah`.

    ``geom`` [P, 6] float64: every primitive's normalised box lo and -hi (the rows of the numpy
    path's ``geom[:6]``; :func:`geometry`), used as one of the two buffers (so overwritten).
    Returns left, right, start, count [B] int64 (breadth-first node order), perm [P] int64 and
    nodes per level [L] int64.

    Every node's items sit at its own rows start ... start + count - 1 of one of two buffers
    (the numpy path compacts them instead; the order within a node is the same); a level reads
    one buffer and partitions into the other, and a leaf's rows are its final ``perm`` rows.
    Each node's bounds (box and centroid bounds, :func:`_bounds`) come from its parent: the box
    as the union of the parent's bins on its side of the plane (min is exact, so these are the
    minima over the node's items), the centroid bounds from the partition pass. Every buffer is
    allocated once, before the first level, and reused: a level allocates nothing.
    """
    p = geom.shape[0]
    cap = 2 * p
    out_left = np.empty(cap, np.int64)
    out_right = np.empty(cap, np.int64)
    out_start = np.empty(cap, np.int64)
    out_count = np.empty(cap, np.int64)
    per_level = np.empty(cap, np.int64)
    perm = np.empty(p, np.int64)
    ids = (np.arange(p).astype(np.int32), np.empty(p, np.int32))
    gs = (geom, np.empty_like(geom))  # (the rows are overwritten)
    # per level, at most p open nodes (each holds an item): their rows and bounds, ping-pong
    starts = (np.empty(p, np.int64), np.empty(p, np.int64))
    counts = (np.empty(p, np.int64), np.empty(p, np.int64))
    bounds = (np.empty((p, 12)), np.empty((p, 12)))
    first_of = np.empty(p + 1, np.int64)
    chunk_of = np.empty(p, np.int64)
    split = np.empty(p, np.bool_)
    n_left = np.empty(p, np.int64)
    starts[0][0] = 0
    counts[0][0] = p
    _bounds(geom, 0, p, bounds[0][0])
    s_n = 1
    n_out = 0
    n_levels = 0
    cnt = np.empty((3, bins), np.int64)
    box = np.empty((3, bins, 6))  # per axis and bin: the minima of lo xyz and -hi xyz
    runm = np.empty(6)
    a_l = np.empty((3, bins))
    a_r = np.empty((3, bins))
    cost = np.empty((3, bins))
    scale = np.empty(3)
    side = np.empty((2, 12))
    while True:
        src = n_levels % 2
        g, g2 = gs[src], gs[1 - src]
        it, it2 = ids[src], ids[1 - src]
        seg_start, seg_count, nb = starts[src], counts[src], bounds[src]
        new_start, new_count, nbc = starts[1 - src], counts[1 - src], bounds[1 - src]
        # whole-node runs of about `chunk` items, as trail.build._split_level cuts them:
        # searchsorted(ends, m, "left") + 1 for every multiple m of chunk below the total
        total = 0
        for i in range(s_n):
            total += seg_count[i]
        first_of[0] = 0
        c_id = 0
        acc = 0
        nxt = chunk
        for i in range(s_n):
            chunk_of[i] = c_id
            acc += seg_count[i]
            cut = False
            while nxt < total and nxt <= acc:
                cut = True
                nxt += chunk
            if cut and i + 1 < s_n:
                c_id += 1
                first_of[c_id] = i + 1
        first_of[c_id + 1] = s_n
        n_split = 0
        for i in range(s_n):
            split[i] = False
            c = seg_count[i]
            off = seg_start[i]
            if c == 1:  # a leaf whatever its cost
                perm[off] = it[off]
                continue
            ch = chunk_of[i]
            j = i - first_of[ch]
            sc = first_of[ch + 1] - first_of[ch]
            bd = nb[i]
            area = _area(max(-bd[3] - bd[0], 0.0), max(-bd[4] - bd[1], 0.0),
                         max(-bd[5] - bd[2], 0.0))
            nbin = min(bins, c)
            for a in range(3):
                ext = bd[9 + a] - bd[6 + a]
                scale[a] = nbin / ext if ext > 0 else 0.0
            _clear_bins(cnt, box, nbin)
            c0, c1, c2 = bd[6], bd[7], bd[8]
            s0, s1, s2 = scale[0], scale[1], scale[2]
            top = nbin - 1
            for r in range(off, off + c):
                _bin_item(g, r, c0, c1, c2, s0, s1, s2, top, cnt, box)
            # swept areas, shifted as the numpy path's run of this chunk shifts them
            sl = span * np.float64(j)
            sr = span * np.float64(sc - 1 - j)
            # only at non-empty bins: the numpy path's cost is constant from a non-empty bin
            # over the empty ones after it (the same items on either side), and its first
            # cheapest plane is such a bin, so the planes at empty bins can be skipped
            for a in range(3):
                for k in range(6):
                    runm[k] = np.inf
                for t in range(top):
                    if cnt[a, t]:
                        for k in range(6):
                            runm[k] = min(runm[k], box[a, t, k])
                        a_l[a, t] = _swept(runm, sl)
                for k in range(6):
                    runm[k] = np.inf
                for t in range(top, 0, -1):
                    if cnt[a, t]:
                        for k in range(6):
                            runm[k] = min(runm[k], box[a, t, k])
                    if cnt[a, t - 1]:
                        a_r[a, t - 1] = _swept(runm, sr)  # the bins after t - 1
            best_axis = 0
            best = np.inf
            for a in range(3):
                nl = 0
                per_axis = np.inf
                for t in range(nbin):
                    nl += cnt[a, t]
                    nr = c - nl
                    if cnt[a, t] and t < top and nr > 0:
                        cost[a, t] = a_l[a, t] * np.float64(nl) + a_r[a, t] * np.float64(nr)
                    else:
                        cost[a, t] = np.inf
                    per_axis = min(per_axis, cost[a, t])
                if per_axis < best:
                    best = per_axis
                    best_axis = a
            if c <= max_leaf and np.float64(c) * area <= area + best:  # a leaf
                for r in range(off, off + c):
                    perm[r] = it[r]
                continue
            split[i] = True
            q_i = n_split
            n_split += 1
            a = best_axis
            if not np.isfinite(best):  # coincident centroids: split by position
                nleft = c // 2
                for r in range(off, off + c):
                    it2[r] = it[r]
                    for k in range(6):
                        g2[r, k] = g[r, k]
                n_left[i] = nleft
                _bounds(g2, off, off + nleft, nbc[2 * q_i])
                _bounds(g2, off + nleft, off + c, nbc[2 * q_i + 1])
                continue
            plane = top
            for t in range(nbin):
                if cost[a, t] == best:
                    plane = t
                    break
            nleft = 0
            for t in range(plane + 1):
                nleft += cnt[a, t]
            n_left[i] = nleft
            # the children's bounds: boxes from the bins, centroid bounds below
            for q in range(2):
                for k in range(12):
                    side[q, k] = np.inf if k < 9 else -np.inf
            for t in range(nbin):
                q = 0 if t <= plane else 1
                for k in range(6):
                    side[q, k] = min(side[q, k], box[a, t, k])
            ca, sa = bd[6 + a], scale[a]
            wl = off
            wr = off + nleft
            for r in range(off, off + c):
                b = min(max(np.int64((_centroid(g, r, a) - ca) * sa), 0), top)
                if b <= plane:
                    w = wl
                    wl += 1
                    q = 0
                else:
                    w = wr
                    wr += 1
                    q = 1
                it2[w] = it[r]
                for k in range(6):
                    g2[w, k] = g[r, k]
                for k in range(3):
                    x = _centroid(g, r, k)
                    side[q, 6 + k] = min(side[q, 6 + k], x)
                    side[q, 9 + k] = max(side[q, 9 + k], x)
            for k in range(12):
                nbc[2 * q_i, k] = side[0, k]
                nbc[2 * q_i + 1, k] = side[1, k]
        # children of the split nodes, numbered after this level
        base = n_out
        q = 0
        for i in range(s_n):
            if split[i]:
                out_left[n_out + i] = base + s_n + 2 * q
                out_right[n_out + i] = base + s_n + 2 * q + 1
                st, c, nl = seg_start[i], seg_count[i], n_left[i]
                new_start[2 * q], new_count[2 * q] = st, nl
                new_start[2 * q + 1], new_count[2 * q + 1] = st + nl, c - nl
                q += 1
            else:
                out_left[n_out + i] = -1
                out_right[n_out + i] = -1
            out_start[n_out + i] = seg_start[i]
            out_count[n_out + i] = seg_count[i]
        n_out += s_n
        per_level[n_levels] = s_n
        n_levels += 1
        if n_split == 0:
            break
        s_n = 2 * n_split
    # views, not copies: the unused tail was never written, so it holds no pages
    return (out_left[:n_out], out_right[:n_out], out_start[:n_out], out_count[:n_out], perm,
            per_level[:n_levels])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def node_boxes(lo, hi, left, right, start, count, perm):  # pragma: no cover - compiled
    """Exact node boxes [B, 3] of a tree numbered parents first: a leaf's from its primitives'
    boxes lo, hi [P, 3], an interior node's as the union of its children's (the values of
    :func:`trail.build._node_boxes`: min and max are exact, so the order does not matter)."""
    b_n = left.shape[0]
    box_lo = np.empty((b_n, 3))
    box_hi = np.empty((b_n, 3))
    for b in range(b_n - 1, -1, -1):
        if left[b] < 0:
            for a in range(3):
                x, y = np.inf, -np.inf
                for r in range(start[b], start[b] + count[b]):
                    x = min(x, np.float64(lo[perm[r], a]))
                    y = max(y, np.float64(hi[perm[r], a]))
                box_lo[b, a], box_hi[b, a] = x, y
        else:
            for a in range(3):
                box_lo[b, a] = min(box_lo[left[b], a], box_lo[right[b], a])
                box_hi[b, a] = max(box_hi[left[b], a], box_hi[right[b], a])
    return box_lo, box_hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def triangles(v, f):  # pragma: no cover - compiled
    """The triangles ``v[f]`` [F, 3, 3] and their boxes lo, hi [F, 3] (in v's dtype: min and max
    of the three vertices, exact), in one pass; ``f`` is already checked against ``v``."""
    n = f.shape[0]
    tri = np.empty((n, 3, 3), v.dtype)
    lo = np.empty((n, 3), v.dtype)
    hi = np.empty((n, 3), v.dtype)
    for i in range(n):
        for c in range(3):
            x = v[f[i, c]]
            for a in range(3):
                tri[i, c, a] = x[a]
        for a in range(3):
            x0, x1, x2 = tri[i, 0, a], tri[i, 1, a], tri[i, 2, a]
            lo[i, a] = min(min(x0, x1), x2)
            hi[i, a] = max(max(x0, x1), x2)
    return tri, lo, hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def scene_bounds(lo, hi):  # pragma: no cover - compiled
    """``lo.min(axis=0)`` and ``hi.max(axis=0)`` of boxes [P, 3] (P >= 1) as float64 (exact),
    in one pass over the rows."""
    low = np.full(3, np.inf)
    high = np.full(3, -np.inf)
    for r in range(lo.shape[0]):
        for a in range(3):
            low[a] = min(low[a], np.float64(lo[r, a]))
            high[a] = max(high[a], np.float64(hi[r, a]))
    return low, high


@numba.njit(cache=True, nogil=True, error_model="numpy")
def open_area(left, lo, hi):  # pragma: no cover - compiled
    """:func:`trail.build.surface_area` of every binary interior node (``left >= 0``), -inf for
    a leaf: the numpy expression's operations in its order, so the same bits."""
    out = np.empty(left.shape[0])
    for b in range(left.shape[0]):
        if left[b] < 0:
            out[b] = -np.inf
            continue
        d0 = max(hi[b, 0] - lo[b, 0], 0.0)
        d1 = max(hi[b, 1] - lo[b, 1], 0.0)
        d2 = max(hi[b, 2] - lo[b, 2], 0.0)
        out[b] = 2.0 * (d0 * d1 + d1 * d2 + d2 * d0)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def collapse(left, right, start, count, open_area, lo, hi, width):  # pragma: no cover - compiled
    """:func:`trail.build.collapse` of a binary tree with an interior root: the same greedy
    expansion (the interior child of largest ``open_area``, the lowest slot on ties, replaced by
    its left child, its right child in the next free slot), one wide node after another in
    breadth-first order instead of a level of them at a time (each wide node's expansion
    depends only on its own binary node, so the order does not change a slot). Returns lo, hi
    [M, width, 3] float64, kind [M, width] int8, index, count [M, width] int64 and the depth,
    as :class:`trail.build.WideTree` holds them."""
    b_n = left.shape[0]
    cap = max(1, b_n)
    node_of = np.empty(cap, np.int64)  # the binary interior node of every wide node
    level = np.empty(cap, np.int64)
    slots = np.empty((cap, width), np.int64)  # a row is filled when its wide node expands
    area = np.empty(width)
    node_of[0] = 0
    level[0] = 0
    m = 1
    w = 0
    while w < m:
        b = node_of[w]
        s = slots[w]
        s[:] = -1
        s[0], s[1] = left[b], right[b]
        area[0], area[1] = open_area[s[0]], open_area[s[1]]
        used = 2
        while used < width:
            j = 0
            for k in range(1, used):
                if area[k] > area[j]:
                    j = k
            if not area[j] > -np.inf:
                break
            c = s[j]
            s[j], s[used] = left[c], right[c]
            area[j], area[used] = open_area[left[c]], open_area[right[c]]
            used += 1
        for k in range(used):
            if left[s[k]] >= 0:  # an interior child: the next wide node
                node_of[m] = s[k]
                level[m] = level[w] + 1
                m += 1
        w += 1
    out_lo = np.full((m, width, 3), np.inf)
    out_hi = np.full((m, width, 3), -np.inf)
    kind = np.zeros((m, width), np.int8)
    index = np.zeros((m, width), np.int64)
    cnt = np.zeros((m, width), np.int64)
    nxt = 1
    depth = 0
    for w in range(m):
        depth = max(depth, level[w] + 1)
        for k in range(width):
            c = slots[w, k]
            if c < 0:
                continue
            for a in range(3):
                out_lo[w, k, a] = lo[c, a]
                out_hi[w, k, a] = hi[c, a]
            if left[c] >= 0:
                kind[w, k] = NODE
                index[w, k] = nxt
                nxt += 1
            else:
                kind[w, k] = LEAF
                index[w, k] = start[c]
                cnt[w, k] = count[c]
    return out_lo, out_hi, kind, index, cnt, depth
