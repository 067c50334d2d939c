"""The paper's traversal, transcribed into plain Python (float64), as a second reading.

``traversal`` implements :class:`properties.Traversal`. It shares no code with trail's
kernels: its own box test, triangle test, stack and restart trail, written from
the papers (Vaidyanathan, Woop, Benthin, HPG 2019, after Laine, HPG 2010) for a reader,
not for speed. The layout of the arrays it reads is in
:mod:`properties.protocol`.

- :func:`full_stack`: F, the ordinary ordered traversal with a stack that never overflows
  (F+cull: every entry keeps its entry distance and is skipped once a closer hit exists).
- :func:`restart`: R(k), a short stack of k entries and a restart trail, one counter per level:
  ``trail[level] = j < N-1``: the j nearest hit children are finished; ``N-1``: the last one is
  in progress, a pop skips the level. The counter N-1 written by a pop that finished N-1
  children means "N-1 finished", not "in progress": it is the deepest non-zero counter on the
  re-descent that follows, and read there as a count (the fix of the single-sentinel flaw).
- The rules that make restarts sound in rounded arithmetic, stated once: children are ordered
  by (entry distance, slot) and hits by (t, prim); the slab test's far distance is inflated by
  1 + 2 gamma(3) (Ize 2013), so a box the exact ray touches is never missed; a triangle hit
  counts only where the ray is inside the triangle's own bounding box, with t clamped into it,
  so every box that holds the triangle is entered by any ray that hits it, up to that t (the
  cull test can never drop the child that holds the best hit).
"""

from __future__ import annotations

import math

import numpy as np

from .protocol import EMPTY, NODE, Answer

INF = math.inf
GAMMA3 = 3 * 2.0 ** -53 / (1 - 3 * 2.0 ** -53)  # Higham's gamma(3) in float64
ROOT = (NODE, 0, 0)  # a reference: (kind, index, count)


class Ray:
    """One ray in float64, with what every test precomputes: 1/d per axis (+-inf for a zero
    component), and the watertight test's shear (Woop, Benthin, Wald 2013)."""

    def __init__(self, o, d, tmin, tmax):
        self.o, self.d = [float(x) for x in o], [float(x) for x in d]
        self.tmin, self.tmax = float(tmin), float(tmax)
        self.valid = (all(map(math.isfinite, self.o + self.d)) and any(self.d)
                      and not math.isnan(self.tmin) and not math.isnan(self.tmax) and self.tmin <= self.tmax)
        if not self.valid:
            return
        self.neg = [math.copysign(1.0, x) < 0 for x in self.d]
        self.inv = [1.0 / x if x else math.copysign(INF, x) for x in self.d]
        kz = max(range(3), key=lambda a: abs(self.d[a]))
        kx, ky = (kz + 1) % 3, (kz + 2) % 3
        if self.d[kz] < 0:
            kx, ky = ky, kx  # keep the winding
        self.k = (kx, ky, kz)
        self.shear = (self.d[kx] / self.d[kz], self.d[ky] / self.d[kz], 1.0 / self.d[kz])


def slab(ray: Ray, lo, hi):
    """(near, far) distances of the ray's line through the box [lo, hi], far inflated by
    1 + 2 gamma(3). Near and far planes are chosen by the sign of the direction, so an empty
    box (lo = +inf, hi = -inf) always gives entry > exit; 0 * inf (the origin on a plane of a
    zero direction component) reads as inside that slab."""
    t_near, t_far = -INF, INF
    for a in range(3):
        near, far = (hi[a], lo[a]) if ray.neg[a] else (lo[a], hi[a])
        tn = (near - ray.o[a]) * ray.inv[a]
        tf = (far - ray.o[a]) * ray.inv[a]
        t_near = t_near if tn != tn else max(t_near, tn)
        t_far = t_far if tf != tf else min(t_far, tf)
    return t_near, t_far + abs(t_far) * (2 * GAMMA3)


def triangle(ray: Ray, v):
    """(t, u, v) of the ray against the triangle v [3 vertices][3], or None. The watertight test
    (Woop et al. 2013) in float64: the vertices relative to the origin, sheared so the ray is the
    +z axis; the hit is inside when the three edge functions do not have mixed signs. Then the
    own-box rule (module docstring) and the interval; t = -0 reads as +0."""
    kx, ky, kz = ray.k
    sx, sy, sz = ray.shear
    rel = [[p[a] - ray.o[a] for a in range(3)] for p in v]
    x = [p[kx] - sx * p[kz] for p in rel]
    y = [p[ky] - sy * p[kz] for p in rel]
    U = x[2] * y[1] - y[2] * x[1]
    V = x[0] * y[2] - y[0] * x[2]
    W = x[1] * y[0] - y[1] * x[0]
    if (U < 0 or V < 0 or W < 0) and (U > 0 or V > 0 or W > 0):
        return None
    det = U + V + W
    if det == 0:
        return None
    t = (U * sz * rel[0][kz] + V * sz * rel[1][kz] + W * sz * rel[2][kz]) / det
    near, far = slab(ray, [min(p[a] for p in v) for a in range(3)], [max(p[a] for p in v) for a in range(3)])
    if not (near <= far and t == t):
        return None
    t = min(max(t, near), far) + 0.0
    if not ray.tmin <= t <= ray.tmax:
        return None
    return t, V / det, W / det


class Scene:
    """The arrays as Python lists (node rows of (kind, index, count, lo, hi) per slot)."""

    def __init__(self, a):
        self.width, self.depth = a.width, a.depth
        kind, index, count = a.kind.tolist(), a.index.tolist(), a.count.tolist()
        lo, hi = a.lo.astype(np.float64).tolist(), a.hi.astype(np.float64).tolist()
        self.nodes = [[(kind[n][s], index[n][s], count[n][s], lo[n][s], hi[n][s]) for s in range(a.width)]
                      for n in range(len(kind))]
        self.tri = a.tri.astype(np.float64).tolist()
        self.prim = a.prim.tolist()


class Walk:
    """What one ray accumulates: the best hit (ties to the smaller prim), the leaves visited,
    the counters, and the query kind's interval rule."""

    def __init__(self, scene: Scene, ray: Ray, query: str):
        self.scene, self.ray, self.query = scene, ray, query
        self.t, self.prim, self.u, self.v = INF, -1, 0.0, 0.0
        self.leaves, self.steps, self.restarts, self.max_stack, self.n_hits = [], 0, 0, 0, 0

    def limit(self) -> float:
        """The far end still searched: it shrinks with the best hit for closest-hit queries."""
        return min(self.t, self.ray.tmax) if self.query == "closest" else self.ray.tmax

    def children(self, node: int):
        """The hit children of a node, nearest first: [(entry, slot, ref)]."""
        out = []
        for s, (kind, index, count, lo, hi) in enumerate(self.scene.nodes[node]):
            if kind == EMPTY:
                continue
            near, far = slab(self.ray, lo, hi)
            entry = max(near, self.ray.tmin)
            if entry <= far and entry <= self.limit():
                out.append((entry, s, (kind, index, count)))
        return sorted(out, key=lambda c: (c[0], c[1]))

    def leaf(self, first: int, count: int):
        """Test the leaf's triangles; True when an any-hit query is done."""
        self.leaves.append(first)
        limit = self.limit()
        for row in range(first, first + count):
            hit = triangle(self.ray, self.scene.tri[row])
            if hit is None or hit[0] > limit:
                continue
            self.n_hits += 1
            p = self.scene.prim[row]
            if (hit[0], p) < (self.t, self.prim if self.prim >= 0 else INF):
                self.t, self.prim, self.u, self.v = hit[0], p, hit[1], hit[2]
        return self.query == "any" and self.prim >= 0


def full_stack(w: Walk, cull: str) -> bool:
    """F (cull "distance": F+cull). Returns False (it always ends)."""
    stack = []  # (ref, entry distance), top at the end
    ref = ROOT
    while True:
        w.steps += 1
        kind, index, count = ref
        if kind == NODE:
            kids = w.children(index)
            stack.extend((r, t) for t, _, r in reversed(kids[1:]))  # far to near
            w.max_stack = max(w.max_stack, len(stack))
            if kids:
                ref = kids[0][2]
                continue
        else:
            w.max_stack = max(w.max_stack, len(stack))
            if w.leaf(index, count):
                return False
        while stack:
            ref, t = stack.pop()
            if not (cull == "distance" and t > w.limit()):
                break
        else:
            return False


def first_left(trail, level: int, m: int, last: int) -> int:
    """The rank (nearest first, among the m hit children) of the first child still to
    traverse at ``level``: the counter c is a count of finished children, except that
    c = N-1 ("last") with a non-zero counter deeper down means the farthest is in progress.
    With only zeros below, this N-1 was written by the pop that just finished N-1 children
    (the fix: read as a count; the single-sentinel flaw reads it as "in progress"
    and re-enters a finished child)."""
    c = trail[level]
    return m - 1 if c == last and any(trail[level + 1:]) else c


def restart(w: Walk, k: int, cull: str) -> bool:
    """R(k) with the restart trail (module docstring). Returns True when it gave up at its
    iteration cap (it never should: theorem 4)."""
    n = w.scene.width
    last = n - 1  # the counter value "the last child is in progress"
    trail = [0] * (w.scene.depth + 1)
    stack = []  # (ref, last-child bit, entry distance), top at the end, at most k entries
    ref, level, visit = ROOT, 0, True
    cap = (len(w.scene.nodes) * n + 2) * (w.scene.depth + 3) * 2
    for _ in range(cap):
        if visit:
            w.steps += 1
            kind, index, count = ref
            if kind == NODE:
                kids = w.children(index)
                first = first_left(trail, level, len(kids), last)
                left = kids[first:] if first >= 0 else []
                if left:
                    if len(left) == 1:
                        trail[level] = last
                    elif k > 0 and cull == "parent":
                        _push(stack, k, (ref, False, None))  # re-intersect this node at pop
                    elif k > 0:
                        for j, (t, _, r) in enumerate(reversed(left[1:])):  # far to near
                            _push(stack, k, (r, j == 0, t))
                    w.max_stack = max(w.max_stack, len(stack))
                    ref, level = left[0][2], level + 1
                    continue
            elif w.leaf(index, count):
                w.max_stack = max(w.max_stack, len(stack))
                return False
            w.max_stack = max(w.max_stack, len(stack))
        # pop: the deepest level above this one whose counter is not "last"
        p = next((p for p in range(level - 1, -1, -1) if trail[p] != last), None)
        if p is None:
            return False
        trail[p] += 1
        trail[p + 1:] = [0] * (len(trail) - p - 1)
        if not stack:
            w.restarts += 1
            ref, level, visit = ROOT, 0, True
            continue
        ref, is_last, t = stack.pop()
        if is_last:
            trail[p] = last
        visit = not (cull == "distance" and t > w.limit())  # a culled entry counts as finished
        level = p if cull == "parent" else p + 1
    return True


def _push(stack, k, entry):
    if len(stack) == k:
        del stack[0]  # a full short stack drops its oldest entry
    stack.append(entry)


class Reference:
    """:func:`full_stack` (k = None) and :func:`restart` (k = 0 ... 32) as a
    :class:`properties.Traversal`: every culling variant and query; float64 arithmetic, so
    compared with trail by primitive, t within 1e-5 relative."""

    culls = ("none", "distance", "parent")
    queries = ("closest", "any", "all")
    compare = "prim"
    t_tolerance = 1e-5
    watertight = True

    def trace(self, bvh, rays, *, k, cull="none", query="closest") -> Answer:
        scene = bvh.cache.get("reference")
        if scene is None:
            scene = bvh.cache["reference"] = Scene(bvh)
        walks, exhausted = [], []
        for o, d, t0, t1 in zip(rays.origins, rays.directions, rays.tmin, rays.tmax):
            w = Walk(scene, Ray(o, d, t0, t1), query)
            gave_up = False
            if w.ray.valid:
                gave_up = full_stack(w, cull) if k is None else restart(w, k, cull)
            walks.append(w)
            exhausted.append(gave_up)

        def col(f, dtype):
            return np.array([getattr(w, f) for w in walks], dtype)

        return Answer(t=col("t", np.float64), prim=col("prim", np.int32), u=col("u", np.float64),
                      v=col("v", np.float64), leaves=[w.leaves for w in walks], steps=col("steps", np.int32),
                      restarts=col("restarts", np.int32), max_stack=col("max_stack", np.int32),
                      n_hits=col("n_hits", np.int32), exhausted=np.array(exhausted, bool))


traversal = Reference()
