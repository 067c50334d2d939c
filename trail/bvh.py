"""The scene model: an N-wide BVH over triangles, as flat arrays in a JAX pytree.

Only what traversal needs is stored. Node ``n`` is a row of ``width`` child slots:

=================  ===================  =====================================================
field              shape / dtype        invariant (checked by :func:`validate`)
=================  ===================  =====================================================
``lo``, ``hi``     [M, N, 3] float      slot box. An EMPTY slot holds lo=+inf, hi=-inf; a
                                        used slot holds finite lo <= hi that bound everything
                                        below it (every triangle vertex, every child box).
``kind``           [M, N] int8          EMPTY (0), NODE (1) or LEAF (2).
``index``          [M, N] int32         NODE: child node row (> n, so the tree is acyclic);
                                        LEAF: first triangle of the leaf; EMPTY: 0.
``count``          [M, N] int32         LEAF: triangles in the leaf, 1 ... MAX_LEAF; else 0.
``tri``            [P, 3, 3] float      triangle vertices, in leaf order.
``prim``           [P] int32            the caller's primitive id of each triangle row, or
                                        -1 for a padding row that no leaf references.
=================  ===================  =====================================================

Node 0 is the root, at level 0; a child of a node on level ``L`` is on level ``L + 1``.
Rows not reachable from the root are padding (all slots EMPTY) so that trees of different
sizes can share a few array shapes, hence a few compiled traversals.

Static (hashable) fields: ``width`` N, ``depth`` (number of levels holding interior nodes:
the restart trail needs one counter for each; a padded BVH may declare more, see :func:`pad`),
``max_leaf`` (most triangles in one leaf, or more: the leaf test's row count).

The restart trail stores one counter of ``trail_bits(N) = ceil(log2 N)`` bits per level,
packed into ``trail_words`` 32-bit words with ``32 // bits`` levels per word (no counter
straddles a word). A tree deeper than ``max_depth(N)`` levels is refused.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

EMPTY, NODE, LEAF = 0, 1, 2

MIN_WIDTH, MAX_WIDTH = 2, 16
MAX_LEAF = 16  # a leaf reference packs (count - 1) into 4 bits
MAX_TRAIL_WORDS = 8  # 256 bits of restart trail per ray at most


def trail_bits(width: int) -> int:
    """Bits of one restart-trail counter: values 0 ... N-1 (N-1 is the skip sentinel)."""
    return max(1, math.ceil(math.log2(width)))


def levels_per_word(width: int) -> int:
    return 32 // trail_bits(width)


def max_depth(width: int) -> int:
    """Deepest tree (levels of interior nodes) the restart trail can encode."""
    return MAX_TRAIL_WORDS * levels_per_word(width)


def trail_words(width: int, depth: int) -> int:
    return max(1, -(-depth // levels_per_word(width)))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BVH:
    lo: jax.Array
    hi: jax.Array
    kind: jax.Array
    index: jax.Array
    count: jax.Array
    tri: jax.Array
    prim: jax.Array
    width: int = dataclasses.field(metadata=dict(static=True))
    depth: int = dataclasses.field(metadata=dict(static=True))
    max_leaf: int = dataclasses.field(metadata=dict(static=True))

    @property
    def num_nodes(self) -> int:
        return int(self.lo.shape[0])

    @property
    def num_triangles(self) -> int:
        return int(self.tri.shape[0])

    @property
    def trail_words(self) -> int:
        return trail_words(self.width, self.depth)

    @property
    def full_stack_size(self) -> int:
        """Entries a full stack can hold at most: N-1 pushed per interior level."""
        return max(1, self.depth * (self.width - 1))

    def boxes(self, node):
        """(lo, hi) [N, 3] of one node's slots: what the box test reads (the compressed format,
        :class:`trail.compressed.CompressedBVH`, decodes them here instead)."""
        return self.lo[node], self.hi[node]

    def validate(self) -> "BVH":
        validate(self)
        return self

    def to_numpy(self) -> dict:
        return {f: np.asarray(getattr(self, f)) for f in ARRAY_FIELDS}


ARRAY_FIELDS = ("lo", "hi", "kind", "index", "count", "tri", "prim")


class InvalidBVH(ValueError):
    """A BVH violates one of the invariants documented in :mod:`trail.bvh`."""


def from_arrays(lo, hi, kind, index, count, tri, prim, *, width=None, check=True) -> BVH:
    """Make a :class:`BVH` from numpy arrays, computing depth and max_leaf, and validate it.

    The float dtype of ``tri`` (float32 or float64) is the dtype of the whole BVH.
    """
    tri = np.asarray(tri)
    dtype = np.float64 if tri.dtype == np.float64 else np.float32
    kind = np.asarray(kind, np.int8)
    if kind.ndim != 2:
        raise InvalidBVH(f"kind must be [nodes, width], got shape {kind.shape}")
    n = kind.shape[1] if width is None else int(width)
    if not MIN_WIDTH <= n <= MAX_WIDTH:
        raise InvalidBVH(f"width={n} is outside {MIN_WIDTH}...{MAX_WIDTH}")
    arrays = dict(
        lo=np.asarray(lo, dtype),
        hi=np.asarray(hi, dtype),
        kind=kind,
        index=np.asarray(index, np.int32),
        count=np.asarray(count, np.int32),
        tri=np.asarray(tri, dtype).reshape(-1, 3, 3),
        prim=np.asarray(prim, np.int32),
    )
    depth = _depth(arrays["kind"], arrays["index"])
    leaf_counts = arrays["count"][arrays["kind"] == LEAF]
    max_leaf = int(leaf_counts.max()) if leaf_counts.size else 1
    bvh = BVH(**arrays, width=n, depth=depth, max_leaf=max(1, max_leaf))
    if check:
        validate(bvh)
    return on_device(bvh)


def on_device(bvh: BVH) -> BVH:
    """The BVH with its arrays as JAX arrays (so repeated traversals transfer nothing)."""
    if bvh.tri.dtype == np.float64 and not jax.config.jax_enable_x64:
        raise ValueError("a float64 BVH needs jax_enable_x64 (jax.config.update('jax_enable_x64', True) "
                         "or the jax.enable_x64() context); build with dtype=np.float32 otherwise")
    # device_put, not jnp.asarray: the latter compiles a small program for every array shape
    return dataclasses.replace(bvh, **{f: jax.device_put(np.asarray(getattr(bvh, f))) for f in ARRAY_FIELDS})


def node_levels(kind: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Level [M] int32 of every node row reachable from the root (root 0, a child one deeper),
    -1 for rows not reached (padding)."""
    kind, index = np.asarray(kind), np.asarray(index)
    level = np.full(kind.shape[0], -1, np.int32)
    if kind.shape[0] == 0:
        return level
    frontier, seen, depth = np.array([0]), 0, 0
    while frontier.size:
        seen += frontier.size
        if seen > kind.shape[0]:
            raise InvalidBVH("the child references form a cycle or a DAG, not a tree")
        level[frontier] = depth
        depth += 1
        k = kind[frontier]
        frontier = index[frontier][k == NODE]
    return level


def _depth(kind: np.ndarray, index: np.ndarray) -> int:
    """Levels of interior nodes reachable from the root (1 for a root with only leaves)."""
    return int(node_levels(kind, index).max(initial=-1)) + 1


def validate(bvh: BVH, *, compiled: bool = True) -> None:
    """Check every invariant of the scene model; raise :class:`InvalidBVH` naming the first
    violation (node, slot and the values involved).

    ``compiled``: the verdict comes from one compiled pass first (:func:`trail.validity.holds`,
    numba; 3-4x as fast on a million triangles), and the numpy checks, which name
    the violation, run only when it finds one. ``False``: the numpy checks alone (the reference
    that ``tests/test_validate.py`` holds the compiled verdict to). Arrays of other dtypes than
    the builders' (int8 kinds; int32 or int64 indices, counts and prim; float32 or float64) are
    checked by numpy in either case."""
    a = {f: np.asarray(getattr(bvh, f)) for f in ARRAY_FIELDS}
    n = bvh.width
    m = a["kind"].shape[0]
    p = a["tri"].shape[0]
    if not MIN_WIDTH <= n <= MAX_WIDTH:
        raise InvalidBVH(f"width={n} is outside {MIN_WIDTH}...{MAX_WIDTH}")
    if m < 1:
        raise InvalidBVH("a BVH needs at least the root node (nodes=0)")
    for f, shape in (("lo", (m, n, 3)), ("hi", (m, n, 3)), ("kind", (m, n)), ("index", (m, n)),
                     ("count", (m, n)), ("tri", (p, 3, 3)), ("prim", (p,))):
        if a[f].shape != shape:
            raise InvalidBVH(f"{f} has shape {a[f].shape}, expected {shape}")
    if a["lo"].dtype != a["tri"].dtype or a["hi"].dtype != a["tri"].dtype:
        raise InvalidBVH(f"box dtype {a['lo'].dtype} differs from triangle dtype {a['tri'].dtype}")
    if compiled and bvh.depth <= max_depth(n) and _compiled_dtypes(a):
        from . import validity

        ints = np.int32 if all(a[f].dtype == np.int32 for f in _INT_FIELDS) else np.int64
        index, count, prim = (np.ascontiguousarray(a[f], ints) for f in _INT_FIELDS)
        lo, hi, tri = (np.ascontiguousarray(a[f]) for f in ("lo", "hi", "tri"))
        if validity.holds(np.ascontiguousarray(a["kind"]), index, count, lo, hi, tri, prim,
                          bvh.depth, bvh.max_leaf):
            return
        _checks(bvh, a)  # raises, naming the violation
        raise RuntimeError("trail.validity.holds found a violation that validate's numpy checks "
                           "do not: a bug in trail (validate(bvh, compiled=False) is the reference)")
    _checks(bvh, a)


_INT_FIELDS = ("index", "count", "prim")


def _compiled_dtypes(a) -> bool:
    """Whether :func:`trail.validity.holds` takes these arrays (the builders' dtypes)."""
    return (a["kind"].dtype == np.int8 and a["tri"].dtype in (np.float32, np.float64)
            and all(a[f].dtype in (np.int32, np.int64) for f in _INT_FIELDS))


def _checks(bvh: BVH, a) -> None:
    """validate's numpy checks, from the kind values on (shapes and dtypes already checked)."""
    n = bvh.width
    m = a["kind"].shape[0]
    p = a["tri"].shape[0]
    kind, index, count, lo, hi = a["kind"], a["index"], a["count"], a["lo"], a["hi"]
    bad = (kind < EMPTY) | (kind > LEAF)  # EMPTY, NODE, LEAF = 0, 1, 2
    if bad.any():
        i, s = np.argwhere(bad)[0]
        raise InvalidBVH(f"node {i} slot {s}: kind={kind[i, s]} is not EMPTY/NODE/LEAF")
    if not np.isfinite(a["tri"].ravel()).all():
        i = np.argwhere(~np.isfinite(a["tri"]).all(axis=(1, 2)))[0, 0]
        raise InvalidBVH(f"triangle row {i} has a non-finite vertex: {a['tri'][i].tolist()}")

    empty = kind == EMPTY
    (lo_min, lo_max), (hi_min, hi_max) = _extremes(lo), _extremes(hi)  # over the 3 axes, [M, N]
    if ((lo_min != np.inf) | (hi_max != -np.inf))[empty].any():
        i, s = np.argwhere(empty & ((lo_min != np.inf) | (hi_max != -np.inf)))[0]
        raise InvalidBVH(f"node {i} slot {s}: an EMPTY slot must hold lo=+inf, hi=-inf, "
                         f"got lo={lo[i, s].tolist()} hi={hi[i, s].tolist()}")
    used = ~empty
    # finite: no NaN (compares false) and no infinity; lo <= hi on every axis
    le = lo <= hi
    finite = ((lo_min > -np.inf) & (lo_max < np.inf) & (hi_min > -np.inf) & (hi_max < np.inf)
              & le[..., 0] & le[..., 1] & le[..., 2])
    if (used & ~finite).any():
        i, s = np.argwhere(used & ~finite)[0]
        raise InvalidBVH(f"node {i} slot {s}: box lo={lo[i, s].tolist()} hi={hi[i, s].tolist()} "
                         "is not finite with lo <= hi")

    if bvh.depth > max_depth(n):
        raise InvalidBVH(f"tree depth {bvh.depth} exceeds the restart trail's limit "
                         f"{max_depth(n)} levels for width {n} ({trail_bits(n)} bits per level, "
                         f"{MAX_TRAIL_WORDS} words)")

    # walk the tree from the root one level at a time (vectorised over the level's nodes, in
    # breadth-first order): references, reachability, containment
    used_rows = _check_levels(kind, index, count, lo, hi, a["tri"], n, m, p)
    prim = a["prim"]
    if (prim[~used_rows] != -1).any():
        r = np.flatnonzero(~used_rows & (prim != -1))[0]
        raise InvalidBVH(f"triangle row {r} (prim {prim[r]}) is in no leaf; padding rows need prim=-1")
    if (prim[used_rows] < 0).any():
        r = np.flatnonzero(used_rows & (prim < 0))[0]
        raise InvalidBVH(f"triangle row {r} is in a leaf but has prim={prim[r]}")
    ids = prim[used_rows]
    if ids.size and ids.max() < 4 * ids.size + 1024:  # ids are >= 0: count them
        times = np.bincount(ids)
        dup = np.flatnonzero(times > 1)
    else:
        s = np.sort(ids)
        dup = s[1:][s[1:] == s[:-1]]
    if dup.size:
        raise InvalidBVH(f"primitive {dup[0]} appears in more than one triangle row")
    depth = _depth(kind, index)
    if depth > bvh.depth:  # more is allowed: a trail sized for a deeper tree (trail.bvh.pad)
        raise InvalidBVH(f"static depth={bvh.depth} but the tree has {depth} interior levels")
    leaf_counts = count[kind == LEAF]
    if leaf_counts.size and leaf_counts.max() > bvh.max_leaf:
        raise InvalidBVH(f"static max_leaf={bvh.max_leaf} but a leaf holds {leaf_counts.max()} triangles")



def _slot_union(boxes, op):
    """op (np.minimum or np.maximum) over the slots of boxes [c, N, 3] -> [c, 3], slot by slot:
    faster than a reduction over the short slot axis."""
    out = boxes[:, 0].copy()
    for s in range(1, boxes.shape[1]):
        op(out, boxes[:, s], out=out)
    return out


def _extremes(box):
    """Per slot, the smallest and the largest of a box corner's 3 coordinates [M, N] (NaN when
    one is NaN): elementwise over the axes, which is faster than a reduction over a length-3
    axis."""
    x, y, z = box[..., 0], box[..., 1], box[..., 2]
    return np.minimum(np.minimum(x, y), z), np.maximum(np.maximum(x, y), z)


def _check_levels(kind, index, count, lo, hi, tri, n, m, p):
    """The tree walk of :func:`validate`; returns ``used`` [P]: whether each triangle row is in
    a leaf."""
    reached = np.zeros(m, bool)
    reached[0] = True
    parent = np.full(m, -1, np.int64)
    frontier = np.zeros(1, np.int64)
    leaf_node, leaf_slot = [], []
    while frontier.size:
        # np.take: several times faster than fancy indexing of 2-D arrays
        k, idx, cnt = (np.take(x, frontier, axis=0) for x in (kind, index, count))
        node_of = np.broadcast_to(frontier[:, None], k.shape)
        is_node, is_leaf = k == NODE, k == LEAF
        bad = is_node & ~((node_of < idx) & (idx < m))
        if bad.any():
            i, s = np.argwhere(bad)[0]
            raise InvalidBVH(f"node {frontier[i]} slot {s}: child node {idx[i, s]} is not in "
                             f"{frontier[i] + 1}...{m - 1} (children follow their parent)")
        bad = is_node & (cnt != 0)
        if bad.any():
            i, s = np.argwhere(bad)[0]
            raise InvalidBVH(f"node {frontier[i]} slot {s}: interior child has count={cnt[i, s]}, expected 0")
        bad = (k == EMPTY) & ((idx != 0) | (cnt != 0))
        if bad.any():
            i, s = np.argwhere(bad)[0]
            raise InvalidBVH(f"node {frontier[i]} slot {s}: EMPTY slot has index={idx[i, s]} "
                             f"count={cnt[i, s]}, expected 0 and 0")
        child = idx[is_node].astype(np.int64)
        parents = node_of[is_node]
        # a child referenced twice: already reached, or twice in this level (the level's
        # children are distinct exactly when they are strictly increasing once sorted)
        srt = np.sort(child)
        if reached[child].any() or (srt[1:] == srt[:-1]).any():
            uniq, first_at, times = np.unique(child, return_index=True, return_counts=True)
            at = np.searchsorted(uniq, child)
            twice = reached[child] | ((times[at] > 1) & (np.arange(child.size) != first_at[at]))
            j = int(np.flatnonzero(twice)[0])
            c = int(child[j])
            other = parent[c] if reached[c] else parents[first_at[at[j]]]
            raise InvalidBVH(f"node {c} is referenced twice (node {other} and {parents[j]})")
        parent[child] = parents
        reached[child] = True
        if child.size:
            kids = np.take(kind, child, axis=0) != EMPTY  # [c, N]
            none = ~kids.any(axis=1)
            if none.any():
                j = int(np.flatnonzero(none)[0])
                i, s = np.argwhere(is_node)[j]
                raise InvalidBVH(f"node {child[j]} (child of node {frontier[i]} slot {s}) has no children")
            # EMPTY slots hold +inf / -inf (checked): the union of a node's slots is its children's
            inner_lo = _slot_union(np.take(lo, child, axis=0), np.minimum)
            inner_hi = _slot_union(np.take(hi, child, axis=0), np.maximum)
            at = parents * n + np.nonzero(is_node)[1]  # the parents' slots, as rows of [M * N, 3]
            outer_lo, outer_hi = np.take(lo.reshape(-1, 3), at, axis=0), np.take(hi.reshape(-1, 3), at, axis=0)
            out = (inner_lo < outer_lo) | (inner_hi > outer_hi)
            bad = out[:, 0] | out[:, 1] | out[:, 2]
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                i, s = np.argwhere(is_node)[j]
                raise InvalidBVH(f"node {frontier[i]} slot {s}: box lo={outer_lo[j].tolist()} "
                                 f"hi={outer_hi[j].tolist()} does not bound its children's "
                                 f"boxes lo={inner_lo[j].tolist()} hi={inner_hi[j].tolist()}")
        i, s = np.nonzero(is_leaf)
        leaf_node.append(frontier[i])
        leaf_slot.append(s)
        frontier = child
    node = np.concatenate(leaf_node)
    slot = np.concatenate(leaf_slot)
    first = index[node, slot].astype(np.int64)
    cnt = count[node, slot].astype(np.int64)
    bad = (cnt < 1) | (cnt > MAX_LEAF)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise InvalidBVH(f"node {node[j]} slot {slot[j]}: leaf count={cnt[j]} is outside 1...{MAX_LEAF}")
    bad = (first < 0) | (first + cnt > p)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise InvalidBVH(f"node {node[j]} slot {slot[j]}: leaf triangles {first[j]}...{first[j] + cnt[j] - 1} "
                         f"are outside the {p} triangle rows")
    # leaves in row order: no two share a row exactly when each ends before the next starts
    by_row = np.argsort(first, kind="stable")
    node, slot, first, cnt = node[by_row], slot[by_row], first[by_row], cnt[by_row]
    ends = first + cnt
    if (first[1:] < ends[:-1]).any():
        leaf_of_row = np.repeat(np.arange(node.size), cnt)
        rows = np.repeat(first - np.cumsum(cnt) + cnt, cnt) + np.arange(leaf_of_row.size)
        r = int(np.flatnonzero(np.bincount(rows, minlength=p) > 1)[0])
        la, lb = leaf_of_row[np.flatnonzero(rows == r)[:2]]
        raise InvalidBVH(f"triangle row {r} is in two leaves (node {node[la]} slot {slot[la]} and "
                         f"node {node[lb]} slot {slot[lb]})")
    used = np.cumsum(np.bincount(first, minlength=p + 1) - np.bincount(ends, minlength=p + 1))[:p] > 0
    tiled = first.size and first[0] == 0 and ends[-1] == p and (first[1:] == ends[:-1]).all()
    v = tri if tiled else np.compress(used, tri, axis=0)  # the rows in leaves, in row order
    blo = np.repeat(np.take(lo.reshape(-1, 3), node * n + slot, axis=0), cnt, axis=0)
    bhi = np.repeat(np.take(hi.reshape(-1, 3), node * n + slot, axis=0), cnt, axis=0)
    # every vertex inside its leaf's box: one pass over all of them, rows only on a failure
    if (v < blo[:, None]).any() or (v > bhi[:, None]).any():
        vlo = np.minimum(np.minimum(v[:, 0], v[:, 1]), v[:, 2])  # [R, 3]: each triangle's box
        vhi = np.maximum(np.maximum(v[:, 0], v[:, 1]), v[:, 2])
        out = (vlo < blo) | (vhi > bhi)
        bad = out[:, 0] | out[:, 1] | out[:, 2]
        j = np.repeat(np.arange(node.size), cnt)[int(np.flatnonzero(bad)[0])]
        vs = tri[first[j]:first[j] + cnt[j]].reshape(-1, 3)
        raise InvalidBVH(f"node {node[j]} slot {slot[j]}: leaf box lo={lo[node[j], slot[j]].tolist()} "
                         f"hi={hi[node[j], slot[j]].tolist()} does not bound its triangles "
                         f"lo={vs.min(0).tolist()} hi={vs.max(0).tolist()}")
    unreached = np.flatnonzero(~reached & (kind != EMPTY).any(axis=1))
    if unreached.size:
        raise InvalidBVH(f"node {unreached[0]} is not reachable from the root but is not an all-EMPTY padding row")
    return used


def next_bucket(n: int, *, minimum: int = 8, per_octave: int = 1) -> int:
    """The bucket size an array of n rows is padded to: the smallest size >= max(n, minimum) of
    the form ``m * 2**e`` with ``per_octave <= m < 2 * per_octave`` (``per_octave=1``: the next
    power of two; 4: at most 25% padding, four buckets per doubling). ``per_octave`` must be a
    power of two."""
    if per_octave < 1 or per_octave & (per_octave - 1):
        raise ValueError(f"per_octave={per_octave} must be a power of two")
    n = max(int(n), int(minimum), 1)
    e = max(0, (n - 1).bit_length() - per_octave.bit_length())  # n - 1 < 2 * per_octave * 2**e
    return -(-n // (1 << e)) * (1 << e)


# what pads a row of each array: node rows are all-EMPTY, triangle rows unreferenced (prim -1)
_FILL = {"lo": np.inf, "hi": -np.inf, "prim": -1}
_TRIANGLE_FIELDS = ("tri", "prim")
_SLOT_FIELDS = ("lo", "hi", "qlo", "qhi", "kind", "index", "count")


def pad(bvh, *, width: int | None = None, nodes: int | None = None,
        triangles: int | None = None, depth: int | None = None, max_leaf: int | None = None):
    """The same tree in larger arrays: extra EMPTY slots per node (``width``), extra all-EMPTY
    node rows (``nodes``), extra unreferenced triangle rows (``triangles``, prim = -1), a
    restart trail and full stack sized for ``depth`` levels (>= the tree's, at most
    :func:`max_depth`) and leaves tested ``max_leaf`` rows at a time (the extra rows masked).

    Traversals give the same answers, bit for bit, and the same counts on the padded BVH (the
    extra trail levels stay zero; only the iteration caps, which no ray reaches, grow). Array
    shapes and the static fields are what jit compiles for, so padding trees into a few bucket
    sizes lets many trees share a handful of compiled traversals (:mod:`trail.buckets`).
    Works on a :class:`BVH` and on a :class:`trail.compressed.CompressedBVH` (``width`` only on
    a BVH). Note that a width-padded BVH is a different N-wide BVH to R(k) unless the
    traversal is told the original width (the trail encoding depends on N)."""
    n0, m0, p0 = bvh.width, bvh.num_nodes, bvh.num_triangles
    n = n0 if width is None else int(width)
    m = m0 if nodes is None else int(nodes)
    p = p0 if triangles is None else int(triangles)
    d = bvh.depth if depth is None else int(depth)
    leaf = bvh.max_leaf if max_leaf is None else int(max_leaf)
    if n < n0 or m < m0 or p < p0 or d < bvh.depth or leaf < bvh.max_leaf:
        raise ValueError(f"pad(width={n}, nodes={m}, triangles={p}, depth={d}, max_leaf={leaf}) "
                         f"is smaller than the BVH (width={n0}, nodes={m0}, triangles={p0}, "
                         f"depth={bvh.depth}, max_leaf={bvh.max_leaf})")
    if not n <= MAX_WIDTH:
        raise ValueError(f"width={n} is outside {MIN_WIDTH}...{MAX_WIDTH}")
    if n != n0 and not isinstance(bvh, BVH):
        raise ValueError(f"pad(width={n}) needs a trail.BVH, got {type(bvh).__name__}")
    if d > max_depth(n0):  # the trail encodes the tree's own width (the harness pads N to 16)
        raise ValueError(f"depth={d} exceeds max_depth({n0})={max_depth(n0)}")
    if leaf > MAX_LEAF:
        raise ValueError(f"max_leaf={leaf} is outside 1...{MAX_LEAF}")
    arrays = {}
    for f in dataclasses.fields(bvh):
        if f.metadata.get("static"):
            continue
        a = np.asarray(getattr(bvh, f.name))
        rows = p if f.name in _TRIANGLE_FIELDS else m
        shape = (rows, n) + a.shape[2:] if f.name in _SLOT_FIELDS else (rows,) + a.shape[1:]
        if shape == a.shape:
            arrays[f.name] = getattr(bvh, f.name)
            continue
        out = np.full(shape, _FILL.get(f.name, 0), a.dtype)
        out[tuple(slice(0, s) for s in a.shape)] = a
        arrays[f.name] = jax.device_put(out)
    return dataclasses.replace(bvh, **arrays, width=n, depth=d, max_leaf=leaf)
