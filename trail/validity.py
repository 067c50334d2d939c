"""The verdict of :func:`trail.bvh.validate` as one compiled pass (numba): whether a BVH's
arrays hold every invariant of the scene model, without saying which one fails.

:func:`trail.bvh.validate` asks :func:`holds` first and, only when it answers False, runs its
numpy checks, which find the first violation and name it. So the messages have one source, and
this pass only has to give the numpy checks' verdict: every check of theirs from the kind values
on (the shapes, dtypes and static depth limit stay in Python), over the same rows:

* every row: kind in EMPTY/NODE/LEAF; an EMPTY slot's box lo = +inf, hi = -inf; a used slot's
  box finite with lo <= hi; every triangle vertex finite;
* every node reached from the root (in row order: a child's row is after its parent's, which
  is checked, so a node's parent is met first): a NODE slot's child row in parent + 1 ... M - 1,
  count 0, not referenced before, with a used slot, and its slots' union inside the parent's
  slot box; an EMPTY slot's index and count 0; a LEAF slot's count 1 ... MAX_LEAF and rows
  inside 0 ... P - 1, no row in two leaves, every vertex of its rows inside the slot box;
* a row not reached: all slots EMPTY;
* triangle rows: prim -1 exactly on the rows no leaf holds, no prim id twice;
* the tree's levels at most the static ``depth``, leaf counts at most the static ``max_leaf``.

(A reached slot's lo <= hi also follows from the containment checks, as every leaf holds a
triangle and every child a used slot; it is checked anyway, as numpy checks it.)

``tests/test_validate.py`` holds the two to the same verdict: on valid trees of every builder and
width, on each of its planted violations, and on random corruptions of small trees.
``python scripts/build_phases.py`` times both: on a million triangles (bunny subdivided, and the
1.3M-triangle sphere; width 8, one core) 52 and 91 ms against 212 and 291 ms for the numpy
checks alone (``validate(bvh, compiled=False)``), on a 3,476-triangle mesh 0.1 ms against 1 ms
(there the numpy checks' time is their per-level calls).
"""

from __future__ import annotations

import numba
import numpy as np

from .bvh import EMPTY, LEAF, MAX_LEAF, NODE


@numba.njit(cache=True, nogil=True, error_model="numpy")
def holds(kind, index, count, lo, hi, tri, prim, depth, max_leaf):  # pragma: no cover - compiled
    """True when the arrays (shapes already checked: [M, N] slots, [M, N, 3] boxes, [P, 3, 3]
    triangles, [P] prim) pass every check of :func:`trail.bvh.validate` from the kind values on,
    for a BVH of static ``depth`` and ``max_leaf``."""
    m, n = kind.shape
    p = tri.shape[0]
    inf = np.inf
    ok = True  # (the box and vertex comparisons accumulate: one test after each pass)
    for i in range(m):
        for s in range(n):
            k = kind[i, s]
            if k != EMPTY and k != NODE and k != LEAF:
                return False
            if k == EMPTY:
                for a in range(3):
                    ok &= (lo[i, s, a] == inf) & (hi[i, s, a] == -inf)
            else:
                for a in range(3):
                    x, y = lo[i, s, a], hi[i, s, a]
                    ok &= (abs(x) < inf) & (abs(y) < inf) & (x <= y)
    flat = tri.reshape(-1)
    for j in range(flat.size):
        ok &= abs(flat[j]) < inf
    if not ok:
        return False
    reached = np.zeros(m, np.bool_)
    level = np.zeros(m, np.int64)
    covered = np.zeros(p, np.bool_)
    reached[0] = True
    levels = 1
    for i in range(m):
        if not reached[i]:
            for s in range(n):
                if kind[i, s] != EMPTY:
                    return False
            continue
        for s in range(n):
            k = kind[i, s]
            idx = np.int64(index[i, s])
            cnt = np.int64(count[i, s])
            if k == EMPTY:
                if idx != 0 or cnt != 0:
                    return False
            elif k == NODE:
                if not (i < idx < m) or cnt != 0 or reached[idx]:
                    return False
                reached[idx] = True
                level[idx] = level[i] + 1
                levels = max(levels, level[idx] + 1)
                used = False
                for t in range(n):
                    used |= kind[idx, t] != EMPTY
                    for a in range(3):  # (EMPTY slots hold +inf / -inf: they bound nothing)
                        ok &= (lo[idx, t, a] >= lo[i, s, a]) & (hi[idx, t, a] <= hi[i, s, a])
                if not used:
                    return False
            else:  # LEAF
                if cnt < 1 or cnt > MAX_LEAF or cnt > max_leaf or idx < 0 or idx + cnt > p:
                    return False
                for r in range(idx, idx + cnt):
                    if covered[r]:
                        return False
                    covered[r] = True
                    for c in range(3):
                        for a in range(3):
                            x = tri[r, c, a]
                            ok &= (x >= lo[i, s, a]) & (x <= hi[i, s, a])  # (all finite)
    if not ok:
        return False
    if levels > depth:
        return False
    top = -1
    held = 0
    for r in range(p):
        if covered[r]:
            if prim[r] < 0:
                return False
            top = max(top, np.int64(prim[r]))
            held += 1
        elif prim[r] != -1:
            return False
    if held == 0:
        return True
    if top < 4 * held + 1024:  # ids are >= 0: mark them
        seen = np.zeros(top + 1, np.bool_)
        for r in range(p):
            if covered[r]:
                if seen[prim[r]]:
                    return False
                seen[prim[r]] = True
        return True
    ids = np.empty(held, np.int64)
    j = 0
    for r in range(p):
        if covered[r]:
            ids[j] = prim[r]
            j += 1
    ids.sort()
    for j in range(1, held):
        if ids[j] == ids[j - 1]:
            return False
    return True
