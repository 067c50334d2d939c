"""BVHs of any given shape, for fuzzers: a tree written as nested Python lists, and back.

A *tree* is the root node. A node is a list of exactly ``width`` slots; a slot is

* ``None``: an EMPTY slot,
* a list: an interior child node (recursively),
* a tuple of ints: a LEAF holding those rows of ``triangles`` (1 ... 16 of them).

Any shape is allowed (unbalanced, single-child nodes, empty slots anywhere, chains as deep as
:func:`trail.bvh.max_depth`); every triangle must be in exactly one leaf. Only the root may have
no used slot, and then there are no triangles. Example, width 3::

    [(0, 1), [None, (2,), None], None]

Orders. Node rows are numbered in depth-first pre-order (root 0, then the first child's
subtree, ...), so children follow their parents. The *used slots* are also taken in
depth-first pre-order: a node's slots in slot order, each interior slot followed by the used
slots below it; a ``slack`` array has one row per used slot in that order, and leaves store
their triangles in that order too.
"""

from __future__ import annotations

import numbers

import jax
import numpy as np

from .build import _check_dtype, _check_width, check_depth, round_outward
from .bvh import BVH, EMPTY, LEAF, MAX_LEAF, NODE, from_arrays


def from_topology(tree, triangles, *, width=None, slack=0.0, pad_nodes=None, pad_triangles=None,
                  dtype=None, check=True) -> BVH:
    """The BVH of exactly the shape ``tree`` (see the module docstring) over ``triangles``.

    ``triangles`` [P, 3, 3] real, finite; the prim id of a triangle is its row in
    ``triangles``. ``width`` defaults to the length of the root list. Boxes are tight (float64
    unions of the dtype-rounded vertices), then grown by ``slack`` bottom-up, then rounded
    outward to ``dtype`` (None: float64 if ``triangles`` are float64 and jax_enable_x64 is on,
    which a float64 BVH needs, else float32). ``slack`` is a non-negative float (a margin on
    every side of every used slot's box) or an array [S, 2, 3] of non-negative margins per used
    slot in pre-order (row 0 is taken from lo, row 1 added to hi; S = :func:`slot_count`). A parent slot's box bounds its children's grown boxes before
    its own slack is added, so every box still contains everything below it. ``pad_nodes`` /
    ``pad_triangles`` pad the node rows (all EMPTY) and triangle rows (zeros, prim -1) to that
    many. Raises ValueError naming the problem (and the slot, as ``tree[i][j]``).
    """
    tri = np.asarray(triangles)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape [P, 3, 3], got shape {tri.shape}")
    if tri.dtype.kind not in "fiu":
        raise ValueError(f"triangles must hold real numbers, got dtype={tri.dtype}")
    if dtype is None:
        x64 = tri.dtype == np.float64 and jax.config.jax_enable_x64
        dtype = np.float64 if x64 else np.float32
    dtype = _check_dtype(dtype)
    with np.errstate(over="ignore"):
        tri = tri.astype(dtype)
    if not np.isfinite(tri).all():
        i = int(np.flatnonzero(~np.isfinite(tri).all(axis=(1, 2)))[0])
        raise ValueError(f"triangles[{i}]={np.asarray(triangles)[i].tolist()} is not finite "
                         f"as {np.dtype(dtype).name}")
    p = tri.shape[0]

    nodes, slots, leaves = _walk(tree, width)
    n = len(nodes[0])
    _check_leaves(leaves, p)
    s_n = len(slots)
    margin = _slack(slack, s_n)

    m = len(nodes)
    m_rows = _pad("pad_nodes", pad_nodes, m, "node rows")
    p_rows = _pad("pad_triangles", pad_triangles, p, "triangle rows")
    kind = np.zeros((m_rows, n), np.int8)
    index = np.zeros((m_rows, n), np.int64)
    count = np.zeros((m_rows, n), np.int64)
    lo = np.full((m_rows, n, 3), np.inf)
    hi = np.full((m_rows, n, 3), -np.inf)
    out_tri = np.zeros((p_rows, 3, 3), dtype)
    prim = np.full(p_rows, -1, np.int64)

    row = 0
    for node, s, value, _ in leaves:  # triangle rows in leaf (pre-)order
        kind[node, s], index[node, s], count[node, s] = LEAF, row, len(value)
        out_tri[row:row + len(value)] = tri[list(value)]
        prim[row:row + len(value)] = value
        row += len(value)
    for node, s, child in slots:
        if child is not None:
            kind[node, s], index[node, s] = NODE, child
    # boxes, bottom-up: children have larger rows than their parents
    tri64 = out_tri.astype(np.float64)
    order = sorted(range(s_n), key=lambda k: slots[k][0], reverse=True)
    for k in order:
        node, s, child = slots[k]
        if child is None:
            v = tri64[index[node, s]:index[node, s] + count[node, s]].reshape(-1, 3)
            b_lo, b_hi = v.min(axis=0), v.max(axis=0)
        else:
            used = kind[child] != EMPTY
            b_lo, b_hi = lo[child][used].min(axis=0), hi[child][used].max(axis=0)
        lo[node, s], hi[node, s] = b_lo - margin[k, 0], b_hi + margin[k, 1]
    lo, hi = round_outward(lo, hi, dtype)
    return from_arrays(lo, hi, kind, index, count, out_tri, prim, width=n, check=check)


def to_topology(bvh: BVH):
    """(tree, triangles) with ``from_topology(tree, triangles)`` of the same shape as ``bvh``.

    ``triangles`` [P, 3, 3] (the BVH's dtype) holds the triangle of prim id i in row i; the
    prim ids in leaves must be exactly 0 ... P-1 (padding rows are dropped). Slot order and
    leaf triangle order are kept; node numbering and boxes are not (from_topology renumbers in
    pre-order and recomputes boxes).
    """
    kind, index, count = (np.asarray(getattr(bvh, f)) for f in ("kind", "index", "count"))
    tri, prim = np.asarray(bvh.tri), np.asarray(bvh.prim)
    built = {0: [None] * bvh.width}
    stack = [0]
    ids = []
    while stack:
        node = stack.pop()
        for s in range(bvh.width):
            k = int(kind[node, s])
            if k == NODE:
                c = int(index[node, s])
                if c in built:
                    raise ValueError(f"node {c} is referenced twice: the BVH is not a tree")
                built[c] = [None] * bvh.width
                built[node][s] = built[c]
                stack.append(c)
            elif k == LEAF:
                rows = range(int(index[node, s]), int(index[node, s] + count[node, s]))
                leaf = tuple(int(prim[r]) for r in rows)
                built[node][s] = leaf
                ids.extend(zip(leaf, rows))
    ids.sort()
    got = [i for i, _ in ids]
    if got != list(range(len(got))):
        raise ValueError(f"prim ids in leaves must be 0...{len(got) - 1} once each, got "
                         f"{sorted(set(got))[:8]}{'...' if len(got) > 8 else ''}")
    triangles = tri[[r for _, r in ids]].reshape(-1, 3, 3)
    return built[0], triangles


def node_count(tree) -> int:
    """Interior nodes (lists) in ``tree``, the root included."""
    return sum(1 for _ in _nodes(tree))


def depth(tree) -> int:
    """Levels of interior nodes: 1 for a root whose slots are all leaves or empty."""
    return max(level for _, level in _nodes(tree)) + 1


def slot_count(tree) -> int:
    """Used (non-None) slots in ``tree``: the rows of a per-slot ``slack`` array."""
    return sum(sum(slot is not None for slot in node) for node, _ in _nodes(tree))


def _nodes(tree):
    """(node, level) for every list in ``tree``, depth first; refuses a list met twice."""
    if not isinstance(tree, list):
        raise ValueError(f"tree must be a list of slots (the root node), got {type(tree).__name__}")
    seen = set()
    stack = [(tree, 0)]
    while stack:
        node, level = stack.pop()
        if id(node) in seen:
            raise ValueError("a node list appears twice in the tree (shared or cyclic)")
        seen.add(id(node))
        yield node, level
        stack.extend((slot, level + 1) for slot in reversed(node) if isinstance(slot, list))


def _walk(tree, width):
    """Check ``tree`` and number it.

    Returns nodes (the lists, by row, pre-order), slots [(node row, slot, child row or None
    for a leaf)] for every used slot in pre-order, and leaves [(node row, slot, tuple,
    path)] in pre-order.
    """
    if not isinstance(tree, list):
        raise ValueError(f"tree must be a list of slots (the root node), got {type(tree).__name__}")
    n = len(tree) if width is None else _check_width(width)
    if width is None and not 2 <= n <= 16:
        raise ValueError(f"width={n} (the root's slot count) is outside 2...16")
    if len(tree) != n:
        raise ValueError(f"tree (the root) has {len(tree)} slots but width={n}")
    nodes, paths, slots, leaves = [tree], ["tree"], [], []
    seen = {id(tree)}
    levels = [1]
    stack = [(0, iter(enumerate(tree)))]  # (node row, its remaining slots)
    while stack:
        row, it = stack[-1]
        nxt = next(it, None)
        if nxt is None:
            stack.pop()
            continue
        s, slot = nxt
        path = f"{paths[row]}[{s}]"
        if slot is None:
            continue
        if isinstance(slot, list):
            if id(slot) in seen:
                raise ValueError(f"{path}: this node list appears twice in the tree "
                                 "(shared or cyclic)")
            if len(slot) != n:
                raise ValueError(f"{path}: node has {len(slot)} slots, expected width={n}")
            if all(x is None for x in slot):
                raise ValueError(f"{path}: interior node has no used slot (all {n} are None)")
            seen.add(id(slot))
            slots.append((row, s, len(nodes)))
            nodes.append(slot)
            paths.append(path)
            levels.append(levels[row] + 1)
            stack.append((len(nodes) - 1, iter(enumerate(slot))))
        elif isinstance(slot, tuple):
            if not 1 <= len(slot) <= MAX_LEAF:
                raise ValueError(f"{path}: leaf holds {len(slot)} triangles, expected 1...{MAX_LEAF}")
            for x in slot:
                if isinstance(x, bool) or not isinstance(x, numbers.Integral):
                    raise ValueError(f"{path}: leaf entry {x!r} is not a triangle index (int)")
            slots.append((row, s, None))
            leaves.append((row, s, tuple(int(x) for x in slot), path))
        else:
            raise ValueError(f"{path}: slot of type {type(slot).__name__}; expected None, a list "
                             "(interior node) or a tuple of triangle indices (leaf)")
    check_depth(max(levels), n)
    return nodes, slots, leaves


def _check_leaves(leaves, p):
    """Every triangle index 0 ... p-1 in exactly one leaf."""
    owner = {}
    for _, _, value, path in leaves:
        for t in value:
            if not 0 <= t < p:
                raise ValueError(f"{path}: triangle index {t} is outside 0...{p - 1} "
                                 f"({p} triangles)")
            if t in owner:
                raise ValueError(f"triangle {t} is in two leaves: {owner[t]} and {path}")
            owner[t] = path
    if len(owner) != p:
        missing = next(t for t in range(p) if t not in owner)
        raise ValueError(f"triangle {missing} is in no leaf ({p - len(owner)} of {p} missing)")


def _slack(slack, s_n):
    """Per-slot margins [S, 2, 3] float64 from a float or an [S, 2, 3] array."""
    if isinstance(slack, numbers.Real) and not isinstance(slack, bool):
        value = float(slack)
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"slack={slack!r} must be a finite number >= 0")
        return np.full((s_n, 2, 3), value)
    a = np.asarray(slack, dtype=np.float64) if np.asarray(slack).dtype.kind in "fiu" else None
    if a is None:
        raise ValueError(f"slack must be a number or an array of numbers, got {type(slack).__name__}")
    if a.shape != (s_n, 2, 3):
        raise ValueError(f"slack has shape {a.shape}, expected ({s_n}, 2, 3): one (lo, hi) "
                         "margin per used slot")
    bad = ~(np.isfinite(a) & (a >= 0))
    if bad.any():
        k = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"slack[{k}]={a[k].tolist()} must be finite and >= 0")
    return a


def _pad(name, value, needed, what):
    if value is None:
        return needed
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}={value!r} must be an integer")
    if value < needed:
        raise ValueError(f"{name}={value} is smaller than the {needed} {what} the tree needs")
    return int(value)
