"""Hard cases for the ray-box and ray-triangle arithmetic: scenes and rays that sit exactly where
floating point decides (shared edges, vertices, box faces, zero direction components, huge offsets,
tiny and huge scales, non-finite rays). numpy only; every generator is deterministic given its seed.

Conventions
-----------
* Geometry first goes through :func:`as_dtype` (float32 by default): the arrays returned are
  float64 holding values that are exactly representable in ``dtype``, i.e. exactly the numbers the
  BVH stores and Embree is given. Build the BVH from those same vertices.
* Rays are returned as :class:`Rays`: ``origins``, ``directions`` float64 [n, 3], ``tmin``, ``tmax``
  float64 [n], every finite value exactly representable in ``dtype`` (so the tracer's cast is the
  identity), plus ``kind`` int8 [n] (an index into :data:`KINDS`) and ``target`` int64 [n] (the
  vertex, edge or face aimed at, -1 for none). Directions are *not* normalised: a ray aimed at a
  point ``p`` has ``direction = p - origin`` rounded to ``dtype``, so it reaches ``p`` near t = 1
  (exactly at t = 1 where ``exact_aim`` says so).
* Invalid rays (:func:`invalid_rays`) are the only ones with NaN or inf components.

=====================================================  ==========================================
function                                               returns
=====================================================  ==========================================
``transform(v, offset=, scale=)``                      float64 [V, 3]: ``v * scale + offset``
``as_dtype(x, dtype)``                                 float64 array of ``x`` rounded to dtype
``edges(faces)``                                       int64 [E, 2] unique undirected edges, and
                                                       int64 [E] number of faces using each
``winding_numbers(v, f, points)``                      float64 [n] generalised winding numbers
``surface_distance(v, f, points)``                     float64 [n] unsigned distance to the mesh
``interior_points(v, f, n, seed=)``                    float64 [n, 3] points inside a closed mesh
``inside_rays(v, f, n, seed=)``                        Rays [n]: from interior points, a third
                                                       random, a third at vertices, a third at
                                                       edge midpoints
``axis_rays(v, n, seed=)``                             Rays [n]: axis-parallel directions and
                                                       directions with (signed) zero components
``direction_rays(v, f, n, seed=, origins=)``          Rays [n]: from inside at vertices and edge
                                                       midpoints, in the DIRECTION_CLASSES (zero,
                                                       -0, subnormal and tiny components, axis
                                                       rays), origins sharing the target's
                                                       coordinates
``axis_aligned_faces(v, f)``                           int64 [A], int64 [A]: faces lying in an
                                                       axis plane, and that axis
``face_rays(v, f, n, seed=)``                          Rays [n]: aimed at axis-aligned triangles
                                                       (points, vertices, edges; grazing and
                                                       in-plane rays)
``surface_origin_rays(v, f, n, seed=)``                Rays [n]: origins exactly on triangles
``invalid_rays(v, n, seed=)``                          Rays [n]: NaN / inf / zero direction /
                                                       empty or NaN interval
``degenerate_scene(v, f, n, seed=)``                   (v, f, degenerate [F] bool): the mesh
                                                       plus n zero-area triangles
``degenerate_rays(v, f, degenerate, n, seed=)``        Rays [n] aimed at the degenerate triangles
``exact_aim(rays, v)``                                 bool [n]: origin + direction is exactly
                                                       the aimed vertex
``place(v, placement, lattice=)``                      float64 [V, 3]: v in a placement of
                                                       PLACEMENTS, rounded (exact on a lattice)
``cad_mesh(seed, cells=, tjunctions=, ...)``           CadMesh: a closed CAD-like mesh with
                                                       T-junction slivers, overlaps, duplicates,
                                                       zero-area triangles
``edge_balance(faces)``                                the directed edges whose uses do not
                                                       cancel (empty: a closed 2-chain)
``tjunction_rays(v, tjunctions, n, seed=, origins=)``  Rays [n]: from inside at T-junction
                                                       vertices, split edges, just past them
``fan(center, rim)``                                   float64 [m, 3, 3]: the closed triangle
                                                       fan around a vertex
``fan_covers(tri, direction)``                         bool: the fan covers its centre seen
                                                       along the direction
``axis_frame(direction)``                              the two axes a ray along it is sheared
                                                       into, and its dominant axis
``conformance_square(cells, pixels, seed=)``           ConformanceSquare: the unit square cut
                                                       into cells x cells cells of two
                                                       triangles, vertices at random depths,
                                                       and rays through pixel centres
=====================================================  ==========================================

:data:`TRANSFORMS` names the placements the stability figures use: ``identity``, ``offset-1e5``
(every coordinate + 1e5: float32 keeps ~1/128 of a unit there, so the meshes are quantised and may
self-intersect, but stay closed), ``scale-1e-6`` and ``scale-1e6``; :data:`PLACEMENTS` those of
the crack hunt (offsets of 1e2 ... 1e6 extents, scales 1e-6 ... 1e6).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

KINDS = ("random", "vertex", "edge", "axis", "face-point", "face-vertex", "face-edge", "face-graze",
         "face-in-plane", "on-vertex", "on-face", "on-triangle", "invalid", "empty-interval",
         "degenerate", "tjunction-vertex", "split-edge", "tjunction-near",
         "dir-zero", "dir-signed-zero", "dir-denormal", "dir-tiny", "dir-axis")
KIND = {name: i for i, name in enumerate(KINDS)}

DIRECTION_CLASSES = ("zero", "signed-zero", "denormal", "tiny", "axis")
"""The direction classes of :func:`direction_rays` (kind ``"dir-" + class``): from inside, at a
vertex or an edge midpoint whose coordinate the origin shares, so that the direction has an
exactly zero component (+0.0), -0.0 there, a float32 subnormal there (2^-149 ... 2^-127, which
XLA's CPU backend reads as zero), a tiny one (1e-30 ... 1e-3 of |d|); or an axis-aligned ray
whose origin shares two coordinates with the target (the other components +-0)."""

TRANSFORMS = {
    "identity": dict(offset=0.0, scale=1.0),
    "offset-1e5": dict(offset=1e5, scale=1.0),
    "scale-1e-6": dict(offset=0.0, scale=1e-6),
    "scale-1e6": dict(offset=0.0, scale=1e6),
}


class Rays(NamedTuple):
    """A batch of rays; see the module docstring for the conventions."""

    origins: np.ndarray  # float64 [n, 3]
    directions: np.ndarray  # float64 [n, 3]
    tmin: np.ndarray  # float64 [n]
    tmax: np.ndarray  # float64 [n]
    kind: np.ndarray  # int8 [n], index into KINDS
    target: np.ndarray  # int64 [n], vertex / edge / face id aimed at, or -1

    def __len__(self):
        return int(self.origins.shape[0])

    def take(self, index) -> "Rays":
        return Rays(*(np.asarray(a)[index] for a in self))


def concat(*batches: Rays) -> Rays:
    """One :class:`Rays` of all the batches, in order."""
    if not batches:
        return _empty()
    return Rays(*(np.concatenate([b[i] for b in batches]) for i in range(len(Rays._fields))))


def _empty() -> Rays:
    z3, z = np.zeros((0, 3)), np.zeros(0)
    return Rays(z3, z3.copy(), z, z.copy(), np.zeros(0, np.int8), np.zeros(0, np.int64))


def _rays(o, d, kind, target=None, tmin=0.0, tmax=np.inf, dtype=np.float32) -> Rays:
    n = len(o)
    o = as_dtype(o, dtype)
    d = as_dtype(d, dtype)
    tmin = as_dtype(np.broadcast_to(np.asarray(tmin, np.float64), (n,)), dtype)
    tmax = as_dtype(np.broadcast_to(np.asarray(tmax, np.float64), (n,)), dtype)
    kind = np.broadcast_to(np.asarray(kind, np.int8), (n,)).copy()
    target = np.full(n, -1, np.int64) if target is None else np.asarray(target, np.int64).copy()
    return Rays(o, d, tmin, tmax, kind, target)


# --------------------------------------------------------------------------------------- checks

def _count(name, n):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name}={n!r} must be an integer")
    if n < 0:
        raise ValueError(f"{name}={n} must be >= 0")
    return int(n)


def _mesh(vertices, faces):
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape [V, 3], got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape [F, 3], got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces index outside [0, {len(v)})")
    return v, f.astype(np.int64)


def _dtype(dtype):
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype={dtype} must be float32 or float64")
    return dtype.type


# ----------------------------------------------------------------------------------- geometry

def as_dtype(x, dtype=np.float32):
    """``x`` rounded to ``dtype`` (to nearest), returned as float64. Values beyond the range of
    ``dtype`` become +-inf; NaN stays NaN."""
    with np.errstate(over="ignore", invalid="ignore"):
        return np.asarray(x, np.float64).astype(_dtype(dtype)).astype(np.float64)


def transform(vertices, *, offset=0.0, scale=1.0):
    """``vertices * scale + offset`` in float64 (offset: a scalar added to every coordinate, or a
    [3] vector). Round the result with :func:`as_dtype` before building a BVH."""
    v = np.asarray(vertices, np.float64)
    return v * float(scale) + np.asarray(offset, np.float64)


def edges(faces):
    """Unique undirected edges of a triangle mesh: int64 [E, 2] (lower vertex id first, sorted)
    and int64 [E], how many faces use each edge (2 for every edge of a closed manifold mesh)."""
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.sort(e, axis=1)
    u, counts = np.unique(e, axis=0, return_counts=True)
    return u.reshape(-1, 2), counts.astype(np.int64)


def _bounds(v):
    lo, hi = v.min(axis=0), v.max(axis=0)
    return lo, hi, float(np.linalg.norm(hi - lo))


def winding_numbers(vertices, faces, points, *, chunk: int = 2_000_000):
    """Generalised winding number of each point w.r.t. the mesh (Jacobson et al. 2013), float64 [n]:
    the sum of the signed solid angles of the triangles (van Oosterom & Strackee) over 4 pi. For a
    closed, outward-wound mesh it is 1 inside, 0 outside (an integer off the surface even where the
    mesh self-intersects); a ray from a point with a non-zero winding number must cross the
    surface."""
    v, f = _mesh(vertices, faces)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    A, B, C = (v[f[:, k]].T.copy() for k in range(3))  # [3, F] each
    out = np.zeros(len(p))
    step = max(1, chunk // max(1, len(f)))
    for s in range(0, len(p), step):
        q = p[s:s + step]
        a = [A[k][None, :] - q[:, k, None] for k in range(3)]
        b = [B[k][None, :] - q[:, k, None] for k in range(3)]
        c = [C[k][None, :] - q[:, k, None] for k in range(3)]
        la = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        lb = np.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
        lc = np.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        det = (a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
               + a[2] * (b[0] * c[1] - b[1] * c[0]))
        ab = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
        ac = a[0] * c[0] + a[1] * c[1] + a[2] * c[2]
        bc = b[0] * c[0] + b[1] * c[1] + b[2] * c[2]
        den = la * lb * lc + ab * lc + ac * lb + bc * la
        out[s:s + step] = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)
    return out


def surface_distance(vertices, faces, points, *, within=np.inf, chunk: int = 4_000_000):
    """Unsigned Euclidean distance from each point to the nearest triangle, float64 [n] (closest
    point on a triangle after Ericson, Real-Time Collision Detection, 5.1.5). With a finite
    ``within``, only triangles whose bounding box lies within that distance are examined and
    points farther than ``within`` from every triangle read +inf (much faster)."""
    v, f = _mesh(vertices, faces)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    a0, b0, c0 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    lo = np.minimum(np.minimum(a0, b0), c0)
    hi = np.maximum(np.maximum(a0, b0), c0)
    out = np.full(len(p), np.inf)
    step = max(1, chunk // max(1, len(f)))
    for s in range(0, len(p), step):
        q = p[s:s + step]
        if np.isfinite(within):
            gap = np.maximum(np.maximum(lo[None] - q[:, None], q[:, None] - hi[None]), 0.0)
            near = np.einsum("ijk,ijk->ij", gap, gap) <= within * within
            pi, fi = np.nonzero(near)
        else:
            pi, fi = np.divmod(np.arange(len(q) * len(f)), len(f))
        if pi.size == 0:
            continue
        d2 = _sq_dist_triangles(q[pi], a0[fi], b0[fi], c0[fi])
        best = np.full(len(q), np.inf)
        np.minimum.at(best, pi, d2)
        out[s:s + step] = np.sqrt(best)
    return out


def _sq_dist_triangles(p, a, b, c):
    """Squared distance from points p to triangles a, b, c (all [m, 3], row by row)."""
    dot = lambda x, y: np.einsum("...k,...k->...", x, y)  # noqa: E731

    def seg(x, y):
        e = y - x
        ee = dot(e, e)
        t = np.clip(dot(p - x, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        r = p - (x + t[..., None] * e)
        return dot(r, r)

    ab, ac, ap = b - a, c - a, p - a
    n = np.cross(ab, ac)
    nn = dot(n, n)
    d1, d2 = dot(ab, ap), dot(ac, ap)
    d00, d01, d11 = dot(ab, ab), dot(ab, ac), dot(ac, ac)
    den = d00 * d11 - d01 * d01
    ok = (nn > 0) & (den > 0)
    safe = np.where(ok, den, 1.0)
    w1 = (d11 * d1 - d01 * d2) / safe
    w2 = (d00 * d2 - d01 * d1) / safe
    plane = dot(ap, n) ** 2 / np.where(ok, nn, 1.0)
    inside = ok & (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1)
    edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(inside, plane, edge)


def interior_points(vertices, faces, n: int, *, seed: int, margin: float = 1e-3,
                    dtype=np.float32, max_rounds: int = 64):
    """``n`` points inside a closed mesh, float64 [n, 3], exactly representable in ``dtype``.

    Candidates are, half each, uniform in the bounding box and surface points (uniform by area)
    moved inward along the face normal by a depth log-uniform in [2, 30] times ``margin`` times the
    bounding-box diagonal; all are rounded to ``dtype``. A candidate is kept when its winding number
    (on the given, already rounded vertices) is 1 within 1e-6 and its distance to the surface is at
    least ``margin`` times the bounding-box diagonal (so that "a ray from here must hit" is fair
    whatever the rounding of the triangle test). Raises ValueError when fewer than ``n`` are found
    after ``max_rounds`` rounds of candidates (an open or inverted mesh).
    """
    v, f = _mesh(vertices, faces)
    n = _count("n", n)
    dtype = _dtype(dtype)
    lo, hi, diag = _bounds(v)
    rng = np.random.default_rng(seed)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    prob = area / area.sum() if area.sum() > 0 else None
    found = []
    total, tried = 0, 0
    for _ in range(max_rounds):
        if total >= n:
            break
        rate = max(total / tried, 0.02) if tried else 0.5
        m = int(min(max(64, 1.2 * (n - total) / rate), 50 * n + 64))
        tried += m
        box = lo + rng.random((m - m // 2, 3)) * (hi - lo)
        tri = rng.choice(len(f), size=m // 2, p=prob)
        r1, r2 = rng.random((2, m // 2))
        s = np.sqrt(r1)
        pt = (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]
        nrm = cross[tri] / np.where(area[tri] > 0, area[tri], 1.0)[:, None]
        depth = np.exp(rng.uniform(np.log(2), np.log(30), size=m // 2)) * margin * diag
        cand = as_dtype(np.concatenate([box, pt - depth[:, None] * nrm]), dtype)
        w = winding_numbers(v, f, cand)
        cand = cand[np.abs(w - 1) < 1e-6]
        if len(cand):
            cand = cand[surface_distance(v, f, cand, within=margin * diag) >= margin * diag]
        found.append(cand)
        total += len(cand)
    pts = np.concatenate(found) if found else np.zeros((0, 3))
    if len(pts) < n:
        raise ValueError(f"found only {len(pts)} of n={n} interior points: is the mesh closed and "
                         f"outward-wound, and margin={margin} small enough?")
    return pts[rng.permutation(len(pts))[:n]]


# ------------------------------------------------------------------------------ aimed rays

def _aim(o, p, dtype, *, snap=False, rounds: int = 4):
    """Directions p - o rounded to dtype; with ``snap``, nudge each origin coordinate by a few ulps
    (at most ``rounds`` times) so that p - o is exactly representable where that is possible.
    Returns (origins, directions), both exactly representable in dtype."""
    o = as_dtype(o, dtype)
    d = as_dtype(p - o, dtype)
    if snap:
        for _ in range(rounds):
            bad = (o + d) != p  # o, d, p in dtype: their float64 sum is exact for float32 data
            if not bad.any():
                break
            o = np.where(bad, as_dtype(p - d, dtype), o)
            d = np.where(bad, as_dtype(p - o, dtype), d)
    return o, d


def exact_aim(rays: Rays, vertices):
    """bool [n]: the ray's ``origin + 1 * direction`` is exactly the vertex it aims at (rays of kind
    "vertex", "face-vertex" or "tjunction-vertex" whose target is a vertex id; False for every
    other ray). Exact for
    float32 data (the float64 sum of two float32 values with exponents within 29 of each other is
    exact; a wider spread reads False)."""
    v = np.asarray(vertices, np.float64)
    k = np.isin(rays.kind, [KIND["vertex"], KIND["face-vertex"], KIND["tjunction-vertex"]])
    k &= rays.target >= 0
    out = np.zeros(len(rays), bool)
    i = np.flatnonzero(k)
    out[i] = np.all(rays.origins[i] + rays.directions[i] == v[rays.target[i]], axis=1)
    return out


def _sphere(rng, n):
    d = rng.standard_normal((n, 3))
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.where(norm > 1e-12, norm, 1.0)


def inside_rays(vertices, faces, n: int, *, seed: int, origins=None, pool: int = 4096,
                margin: float = 1e-3, dtype=np.float32):
    """``n`` rays from inside a closed mesh: ray i is "random" (uniform direction) for i % 3 == 0,
    aimed at a vertex for i % 3 == 1 (target: vertex id; origins nudged by ulps so that the aim
    is exact where possible, see :func:`exact_aim`), aimed at the midpoint of an edge shared by
    two faces for i % 3 == 2 (target: edge id in :func:`edges`).

    Origins are drawn with replacement from ``origins`` (float64 [m, 3]), or from
    ``interior_points(vertices, faces, min(n, pool), seed=seed, margin=margin)``. Every ray starts
    inside (winding number 1), so every ray must hit. tmin = 0, tmax = inf.

    Returns:
      :class:`Rays` of length n.
    """
    v, f = _mesh(vertices, faces)
    n = _count("n", n)
    if n == 0:
        return _empty()
    dtype = _dtype(dtype)
    rng = np.random.default_rng(seed)
    if origins is None:
        origins = interior_points(v, f, min(n, pool), seed=int(rng.integers(2**31)), margin=margin,
                                  dtype=dtype)
    origins = as_dtype(origins, dtype)
    o = origins[rng.integers(len(origins), size=n)]
    kind = np.arange(n) % 3
    e, counts = edges(f)
    shared = np.flatnonzero(counts == 2)
    if not shared.size:
        shared = np.arange(len(e))
    used = np.unique(f)
    tv = used[rng.integers(len(used), size=n)]
    te = shared[rng.integers(len(shared), size=n)]
    dirs = _sphere(rng, n)
    # scale the random directions to the scene so their magnitude is like the aimed ones'
    _, _, diag = _bounds(v)
    d_rand = as_dtype(dirs * diag, dtype)
    ov, dv = _aim(o, v[tv], dtype, snap=True)
    mid = 0.5 * (v[e[te, 0]] + v[e[te, 1]])
    oe, de = _aim(o, mid, dtype)
    sel = lambda a, b, c: np.where((kind == 0)[:, None], a, np.where((kind == 1)[:, None], b, c))  # noqa: E731
    out_o = sel(o, ov, oe)
    out_d = sel(d_rand, dv, de)
    target = np.where(kind == 0, -1, np.where(kind == 1, tv, te))
    names = np.array([KIND["random"], KIND["vertex"], KIND["edge"]], np.int8)
    return _rays(out_o, out_d, names[kind], target, dtype=dtype)


# ------------------------------------------------------------------------------ axis rays

def axis_rays(vertices, n: int, *, seed: int, dtype=np.float32):
    """``n`` rays with zero direction components: for i % 4 == 0 an axis direction (+-e_k, the
    other two components +0.0 or -0.0 at random), for i % 4 == 1 a direction with exactly one
    zero component (signed), for i % 4 == 2 and 3 the same two families again. Origins are uniform
    in the bounding box grown by 10%, with each coordinate replaced, with probability 1/2, by a
    vertex coordinate on that axis (so origins lie exactly in the planes of axis-aligned faces and
    of BVH box faces, where a zero direction component makes the slab test read 0 * inf).

    Returns:
      :class:`Rays` of length n, kind "axis", tmin = 0, tmax = inf.
    """
    v = np.asarray(vertices, np.float64)
    n = _count("n", n)
    if n == 0:
        return _empty()
    dtype = _dtype(dtype)
    rng = np.random.default_rng(seed)
    lo, hi, diag = _bounds(v)
    pad = 0.1 * (hi - lo) + 1e-3 * diag
    o = lo - pad + rng.random((n, 3)) * (hi - lo + 2 * pad)
    snap = rng.random((n, 3)) < 0.5
    pick = v[rng.integers(len(v), size=(n, 3)), np.arange(3)[None, :]]
    o = np.where(snap, pick, o)
    axis = rng.integers(3, size=n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    zsign = np.where(rng.random((n, 3)) < 0.5, -0.0, 0.0)
    d = zsign.copy()
    rows = np.arange(n)
    one_zero = (np.arange(n) % 2) == 1
    mags = (0.25 + rng.random((n, 3))) * diag * np.where(rng.random((n, 3)) < 0.5, -1.0, 1.0)
    d = np.where(one_zero[:, None], mags, d)
    d[rows, axis] = np.where(one_zero, zsign[rows, axis], sign * diag)
    return _rays(o, d, KIND["axis"], dtype=dtype)


def direction_rays(vertices, faces, n: int, *, seed: int, origins, classes=None,
                   margin: float = 1e-3, pool: int = 512, tries: int = 6, dtype=np.float32):
    """``n`` rays from inside a closed mesh in the direction classes of :data:`DIRECTION_CLASSES`
    (``classes``, default all of them; ray i gets class i % len(classes), kind ``"dir-" + class``),
    each aimed at a vertex or at the midpoint of an edge (half each; an edge whose end points
    share a coordinate where the mesh has one, so that it lies in the origin's axis plane).

    An origin is a point of ``origins`` (interior points, float64 [m, 3]) with one coordinate
    (two for "axis") replaced by the target's, on a random axis: it lies in the axis plane of the
    target, so ``target - origin`` has an exactly zero component there, and the shear leaves the
    sheared coordinates of every vertex in that plane exactly zero. That component is then +0.0
    ("zero"), -0.0 ("signed-zero"), a float32 subnormal of random sign ("denormal", 2^-149 ...
    2^-127, which XLA's CPU backend reads as zero), +-|d| 10^u with u uniform in [-30, -3]
    ("tiny"); "axis" rays have two such components (+-0 at random) and the third +-(the
    bounding-box diagonal). A moved origin is kept only where it is still inside: winding number
    within 1e-6 of 1 and at least ``margin`` bounding-box diagonals from the surface (a moved
    origin often lands in a face's plane, on the surface: such rays have no inside to start from,
    see docs/watertightness.md). Up to ``pool`` aims of each kind (one or two shared coordinates)
    are drawn, ``tries`` times each at most, and the rays share them (with replacement); an aim
    that found no inside origin keeps its unmoved one (the component is set all the same: not
    aimed exactly, still from inside). So every ray must hit and cross the surface an odd number
    of times. tmin = 0, tmax = inf; ``target``: the vertex id, or the edge id in :func:`edges`.
    """
    v, f = _mesh(vertices, faces)
    n = _count("n", n)
    if n == 0:
        return _empty()
    dtype = _dtype(dtype)
    names = DIRECTION_CLASSES if classes is None else tuple(classes)
    bad = [c for c in names if c not in DIRECTION_CLASSES]
    if bad or not names:
        raise ValueError(f"classes={classes!r}: each must be one of {DIRECTION_CLASSES}")
    rng = np.random.default_rng(seed)
    origins = as_dtype(np.asarray(origins, np.float64).reshape(-1, 3), dtype)
    _, _, diag = _bounds(v)
    e, counts = edges(f)
    two_sided = np.flatnonzero(counts == 2) if (counts == 2).any() else np.arange(len(e))
    flat = two_sided[(v[e[two_sided, 0]] == v[e[two_sided, 1]]).any(axis=1)]
    pool_e = flat if flat.size else two_sided
    used = np.unique(f)

    def aims(m, shared):
        """m aims with ``shared`` (1 or 2) coordinates of the target taken by the origin:
        (origins [m, 3], target points [m, 3], target ids [m], at_vertex [m], axes [m, 2])."""
        at_vertex = np.arange(m) % 2 == 0
        o = origins[rng.integers(len(origins), size=m)]
        pt, tid, axes = np.zeros((m, 3)), np.zeros(m, np.int64), np.zeros((m, 2), np.int64)
        todo = np.arange(m)
        for attempt in range(tries):
            k = todo.size
            if not k:
                break
            tv = used[rng.integers(len(used), size=k)]
            te = pool_e[rng.integers(len(pool_e), size=k)]
            vert = at_vertex[todo]
            p = np.where(vert[:, None], v[tv], 0.5 * (v[e[te, 0]] + v[e[te, 1]]))
            same = v[e[te, 0]] == v[e[te, 1]]  # the edge's axis planes: share those first
            a1 = np.where(vert, rng.integers(3, size=k), np.argmax(same + 0.5 * rng.random((k, 3)), axis=1))
            a2 = (a1 + rng.integers(1, 3, size=k)) % 3
            rows = np.arange(k)
            cand = origins[rng.integers(len(origins), size=k)].copy()
            cand[rows, a1] = p[rows, a1]
            if shared == 2:
                cand[rows, a2] = p[rows, a2]
            cand = as_dtype(cand, dtype)
            # the aim must leave a nonzero component besides the shared ones (a far placement's
            # coarse lattice can make the target differ from the moved origin only there)
            ok = (as_dtype(p - cand, dtype) != 0).any(axis=1)
            ok[ok] = np.abs(winding_numbers(v, f, cand[ok]) - 1) < 1e-6
            if ok.any():
                near = surface_distance(v, f, cand[ok], within=margin * diag) < margin * diag
                ok[np.flatnonzero(ok)[near]] = False
            last = attempt == tries - 1
            take = ok | last  # the last try keeps the aim with the unmoved origin
            rows_t = todo[take]
            o[rows_t] = np.where(ok[take, None], cand[take], o[rows_t])
            pt[rows_t], axes[rows_t] = p[take], np.stack([a1, a2], 1)[take]
            tid[rows_t] = np.where(vert[take], tv[take], te[take])
            todo = todo[~take]
        return o, pt, tid, at_vertex, axes

    cls = np.arange(n) % len(names)
    is_axis = np.array([names[c] == "axis" for c in cls])
    o, p = np.zeros((n, 3)), np.zeros((n, 3))
    target, ax = np.zeros(n, np.int64), np.zeros((n, 2), np.int64)
    for shared, rows in ((1, np.flatnonzero(~is_axis)), (2, np.flatnonzero(is_axis))):
        if not rows.size:
            continue
        ao, ap, at, _, aa = aims(min(rows.size, pool), shared)
        j = np.arange(rows.size) % len(ao) if rows.size <= len(ao) else rng.integers(len(ao), size=rows.size)
        o[rows], p[rows], target[rows], ax[rows] = ao[j], ap[j], at[j], aa[j]
    d = as_dtype(p - o, dtype)
    rows = np.arange(n)
    # an unmoved origin (the last try's fallback) may differ from the target on the chosen axis
    # alone: take the class's component on another axis then, never the dominant one
    dom = np.argmax(np.abs(d), axis=1)
    ax[:, 0] = np.where(~is_axis & (ax[:, 0] == dom), (dom + 1) % 3, ax[:, 0])
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    mag = np.linalg.norm(d, axis=1)
    mag = np.where(mag > 0, mag, diag if diag > 0 else 1.0)
    comp = np.zeros(n)
    for i, name in enumerate(names):
        sel = cls == i
        k = int(sel.sum())
        if name == "signed-zero":
            comp[sel] = -0.0
        elif name == "denormal":
            comp[sel] = sign[sel] * 2.0 ** rng.uniform(-149, -127, size=k)
        elif name == "tiny":
            comp[sel] = sign[sel] * mag[sel] * 10.0 ** rng.uniform(-30, -3, size=k)
    d[rows, ax[:, 0]] = as_dtype(comp, dtype)  # keeps -0.0 and float32 subnormals
    r = np.flatnonzero(is_axis)
    if r.size:  # two zero components of random sign, the third +-diagonal
        third = 3 - ax[r, 0] - ax[r, 1]
        zs = np.where(rng.random((r.size, 2)) < 0.5, -0.0, 0.0)
        d[r, ax[r, 0]], d[r, ax[r, 1]] = zs[:, 0], zs[:, 1]
        d[r, third] = np.where(d[r, third] < 0, -1.0, 1.0) * as_dtype(diag if diag > 0 else 1.0, dtype)
    kinds = np.array([KIND["dir-" + names[c]] for c in cls], np.int8)
    return Rays(o, d, np.zeros(n), np.full(n, np.inf), kinds, target)


# ------------------------------------------------------------------------------ box faces

def axis_aligned_faces(vertices, faces):
    """Faces whose three vertices share one coordinate exactly (they lie in an axis plane, hence
    on the faces of every BVH box that is tight around them): (face ids int64 [A], axis int64 [A]);
    a face in two axis planes at once is degenerate and listed with its first axis."""
    v, f = _mesh(vertices, faces)
    c = v[f]  # [F, 3 vertices, 3 axes]
    flat = (c[:, 0] == c[:, 1]) & (c[:, 1] == c[:, 2])  # [F, 3 axes]
    ids = np.flatnonzero(flat.any(axis=1))
    return ids.astype(np.int64), np.argmax(flat[ids], axis=1).astype(np.int64)


def face_rays(vertices, faces, n: int, *, seed: int, dtype=np.float32):
    """``n`` rays at the axis-aligned triangles of a mesh (see :func:`axis_aligned_faces`), five
    families in turn (i % 5):

    0. "face-point": at a uniform point of the triangle whose plane coordinate is set exactly to
       the plane, from a uniform origin in the bounding box grown by 25%;
    1. "face-vertex": at one of its vertices (aim nudged to be exact where possible);
    2. "face-edge": at the midpoint of one of its edges;
    3. "face-graze": at a point of it, with the direction's plane-normal component 1e-3 ... 1e-6
       of the others (an origin just off the plane, on either side);
    4. "face-in-plane": a ray lying in the plane (origin's plane coordinate equal to the plane,
       direction's normal component +-0.0), through a point of the triangle.

    target: the face id. Returns an empty :class:`Rays` when the mesh has no axis-aligned face.
    """
    v, f = _mesh(vertices, faces)
    n = _count("n", n)
    dtype = _dtype(dtype)
    ids, axes = axis_aligned_faces(v, f)
    if n == 0 or ids.size == 0:
        return _empty()
    rng = np.random.default_rng(seed)
    lo, hi, diag = _bounds(v)
    pick = rng.integers(ids.size, size=n)
    face, ax = ids[pick], axes[pick]
    tri = v[f[face]]  # [n, 3, 3]
    rows = np.arange(n)
    plane = tri[rows, 0, ax]
    r1, r2 = rng.random((2, n))
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    point = as_dtype(np.einsum("ij,ijk->ik", bary, tri), dtype)
    point[rows, ax] = plane  # exactly in the plane
    corner = tri[rows, rng.integers(3, size=n)]
    k = rng.integers(3, size=n)
    emid = 0.5 * (tri[rows, k] + tri[rows, (k + 1) % 3])
    pad = 0.25 * (hi - lo) + 1e-3 * diag
    o = as_dtype(lo - pad + rng.random((n, 3)) * (hi - lo + 2 * pad), dtype)
    fam = np.arange(n) % 5
    o_pt, d_pt = _aim(o, point, dtype)
    o_v, d_v = _aim(o, corner, dtype, snap=True)
    o_e, d_e = _aim(o, emid, dtype)
    # grazing: in-plane direction u, plus a tiny normal component
    u = _sphere(rng, n) * diag
    u[rows, ax] = 0.0
    tiny = 10.0 ** -rng.uniform(3, 6, size=n) * np.where(rng.random(n) < 0.5, -1.0, 1.0)
    d_g = as_dtype(u, dtype)
    d_g[rows, ax] = as_dtype(tiny * np.abs(u).max(axis=1), dtype)
    o_g = as_dtype(point - d_g, dtype)
    # in plane: origin in the plane, direction with a signed zero normal component
    d_p = as_dtype(u, dtype)
    d_p[rows, ax] = np.where(rng.random(n) < 0.5, -0.0, 0.0)
    o_p = as_dtype(point - d_p, dtype)
    o_p[rows, ax] = plane
    out_o = np.select([fam[:, None] == i for i in range(5)], [o_pt, o_v, o_e, o_g, o_p])
    out_d = np.select([fam[:, None] == i for i in range(5)], [d_pt, d_v, d_e, d_g, d_p])
    names = np.array([KIND[k] for k in ("face-point", "face-vertex", "face-edge", "face-graze",
                                        "face-in-plane")], np.int8)
    target = np.where(fam == 1, _vertex_ids(f, face, corner, tri), face)
    return _rays(out_o, out_d, names[fam], target, dtype=dtype)


def _vertex_ids(f, face, corner, tri):
    """The vertex id of ``corner`` [n, 3] among the vertices of faces ``face`` [n]."""
    which = np.argmax(np.all(tri == corner[:, None, :], axis=2), axis=1)
    return f[face, which]


# ------------------------------------------------------------------------------ on the surface

def surface_origin_rays(vertices, faces, n: int, *, seed: int, dtype=np.float32):
    """``n`` rays starting exactly on the surface, three families in turn (i % 3), each with a
    uniform random direction:

    0. "on-vertex": the origin is a vertex (target: vertex id);
    1. "on-face": the origin is a point of an axis-aligned triangle with its plane coordinate
       exactly the plane's (target: face id; falls back to "on-triangle" without such faces);
    2. "on-triangle": the origin is a barycentric point of a random triangle rounded to ``dtype``
       (on the triangle up to that rounding; target: face id).

    A ray starting on a triangle hits it at t = 0 when it is hit at all (tmin = 0 is inclusive).
    """
    v, f = _mesh(vertices, faces)
    n = _count("n", n)
    if n == 0:
        return _empty()
    dtype = _dtype(dtype)
    rng = np.random.default_rng(seed)
    _, _, diag = _bounds(v)
    fam = np.arange(n) % 3
    used = np.unique(f)
    vid = used[rng.integers(len(used), size=n)]
    ids, axes = axis_aligned_faces(v, f)
    rows = np.arange(n)
    r1, r2 = rng.random((2, n))
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    anyf = rng.integers(len(f), size=n)
    p_any = as_dtype(np.einsum("ij,ijk->ik", bary, v[f[anyf]]), dtype)
    if ids.size:
        pick = rng.integers(ids.size, size=n)
        af, ax = ids[pick], axes[pick]
        p_face = as_dtype(np.einsum("ij,ijk->ik", bary, v[f[af]]), dtype)
        p_face[rows, ax] = v[f[af, 0], ax]
    else:
        af, p_face = anyf, p_any
    o = np.select([fam[:, None] == 0, fam[:, None] == 1], [v[vid], p_face], p_any)
    target = np.select([fam == 0, fam == 1], [vid, af], anyf)
    d = _sphere(rng, n) * diag
    kinds = np.array([KIND["on-vertex"], KIND["on-face"] if ids.size else KIND["on-triangle"],
                      KIND["on-triangle"]], np.int8)
    return _rays(o, d, kinds[fam], target, dtype=dtype)


# ------------------------------------------------------------------------------ invalid rays

INVALID_VALUES = (np.nan, np.inf, -np.inf)


def invalid_rays(vertices, n: int, *, seed: int, dtype=np.float32):
    """``n`` rays that must miss everything, in families cycling with i % 10:

    0-5. "invalid": origin component (i % 10 in 0..2) or direction component (3..5) replaced by
         NaN, +inf or -inf (cycling);
    6.   "invalid": every origin and direction component NaN;
    7.   "invalid": zero direction (+-0.0 components);
    8.   "invalid": NaN tmin or NaN tmax (alternating), or tmin > tmax;
    9.   "empty-interval": a valid ray with an interval that holds no finite t: tmin = tmax = +inf,
         or tmax = -inf, or tmin = tmax = -inf (cycling).

    The finite parts are uniform rays through the bounding box (they would hit otherwise).
    """
    v = np.asarray(vertices, np.float64)
    n = _count("n", n)
    if n == 0:
        return _empty()
    dtype = _dtype(dtype)
    rng = np.random.default_rng(seed)
    lo, hi, diag = _bounds(v)
    centre = (lo + hi) / 2
    o = centre + (rng.random((n, 3)) - 0.5) * (hi - lo) * 3
    d = as_dtype(centre + (rng.random((n, 3)) - 0.5) * (hi - lo) * 0.5 - o, dtype)
    o = as_dtype(o, dtype)
    tmin, tmax = np.zeros(n), np.full(n, np.inf)
    fam = np.arange(n) % 10
    cyc = (np.arange(n) // 10) % 3
    bad = np.asarray(INVALID_VALUES)[cyc]
    for k in range(3):
        sel = fam == k
        o[sel, k] = bad[sel]
        sel = fam == 3 + k
        d[sel, k] = bad[sel]
    o[fam == 6] = np.nan
    d[fam == 6] = np.nan
    z = fam == 7
    d[z] = np.where(rng.random((int(z.sum()), 3)) < 0.5, -0.0, 0.0)
    i8 = fam == 8
    tmin = np.where(i8 & (cyc == 0), np.nan, tmin)
    tmax = np.where(i8 & (cyc == 1), np.nan, tmax)
    tmin = np.where(i8 & (cyc == 2), 2.0, tmin)
    tmax = np.where(i8 & (cyc == 2), 1.0, tmax)
    e = fam == 9
    tmin = np.where(e & (cyc == 0), np.inf, tmin)
    tmax = np.where(e & (cyc == 1), -np.inf, tmax)
    tmin = np.where(e & (cyc == 2), -np.inf, tmin)
    tmax = np.where(e & (cyc == 2), -np.inf, tmax)
    kind = np.where(e, KIND["empty-interval"], KIND["invalid"]).astype(np.int8)
    return _rays(o, d, kind, None, tmin, tmax, dtype=dtype)


# ------------------------------------------------------------------------------ degenerate

def degenerate_scene(vertices, faces, n: int, *, seed: int, dtype=np.float32):
    """The mesh plus ``n`` zero-area triangles near its surface, in families cycling with i % 3:

    0. a repeated vertex (a, a, b) of existing vertices;
    1. three distinct points on a line parallel to a coordinate axis (exactly collinear in
       ``dtype``: two coordinates equal);
    2. three distinct points exactly collinear on a general line: a, a + s, a + 2 s with s a
       ``dtype`` vector of few significant bits so that every sum is exact.

    Returns:
      (vertices float64 [V + 3n, 3] exactly representable in dtype, faces int64 [F + n, 3],
      degenerate bool [F + n]): the original faces first.
    """
    v, f = _mesh(vertices, faces)
    n = _count("n", n)
    dtype = _dtype(dtype)
    v = as_dtype(v, dtype)
    rng = np.random.default_rng(seed)
    _, _, diag = _bounds(v)
    fam = np.arange(n) % 3
    base = v[rng.integers(len(v), size=n)]
    other = v[rng.integers(len(v), size=n)]
    # a step of 8 significant bits at a power-of-two scale ~ diag / 64
    scale = 2.0 ** np.floor(np.log2(diag / 64))
    step = np.round(rng.uniform(-1, 1, (n, 3)) * 128) / 128 * scale
    axis = rng.integers(3, size=n)
    rows = np.arange(n)
    step_axis = np.zeros((n, 3))
    step_axis[rows, axis] = step[rows, axis]
    p0 = base
    p1 = np.select([fam[:, None] == 0, fam[:, None] == 1], [base, base + step_axis], base + step)
    p2 = np.select([fam[:, None] == 0, fam[:, None] == 1], [other, base + 2 * step_axis],
                   base + 2 * step)
    p1, p2 = as_dtype(p1, dtype), as_dtype(p2, dtype)
    # keep only exact collinearity: p1 - p0 == p2 - p1 in float64 (exact for float32 data)
    ok = (fam == 0) | np.all((p1 - p0) == (p2 - p1), axis=1)
    p1 = np.where(ok[:, None], p1, p0)  # fall back to a repeated vertex
    nv = len(v)
    new_v = np.stack([p0, p1, p2], axis=1).reshape(-1, 3)
    new_f = nv + np.arange(3 * n).reshape(n, 3)
    degenerate = np.concatenate([np.zeros(len(f), bool), np.ones(n, bool)])
    return np.concatenate([v, new_v]), np.concatenate([f, new_f]).astype(np.int64), degenerate


def degenerate_rays(vertices, faces, degenerate, n: int, *, seed: int, dtype=np.float32):
    """``n`` rays at the degenerate triangles (``degenerate`` bool [F]): each aims from a uniform
    origin in the bounding box grown by 25% at a vertex (i % 3 == 0), an edge midpoint (1) or the
    centroid (2) of one of them; target: the face id. Such a triangle must never be hit (the mesh
    around it may be)."""
    v, f = _mesh(vertices, faces)
    n = _count("n", n)
    dtype = _dtype(dtype)
    ids = np.flatnonzero(np.asarray(degenerate, bool))
    if n == 0 or ids.size == 0:
        return _empty()
    rng = np.random.default_rng(seed)
    lo, hi, diag = _bounds(v)
    face = ids[rng.integers(ids.size, size=n)]
    tri = v[f[face]]
    rows = np.arange(n)
    k = rng.integers(3, size=n)
    fam = np.arange(n) % 3
    target = np.select([fam[:, None] == 0, fam[:, None] == 1],
                       [tri[rows, k], 0.5 * (tri[rows, k] + tri[rows, (k + 1) % 3])],
                       tri.mean(axis=1))
    pad = 0.25 * (hi - lo) + 1e-3 * diag
    o = as_dtype(lo - pad + rng.random((n, 3)) * (hi - lo + 2 * pad), dtype)
    o, d = _aim(o, target, dtype)
    return _rays(o, d, KIND["degenerate"], face, dtype=dtype)


# ------------------------------------------------------------------------------ placements at every scale

PLACEMENTS = {
    "identity": dict(extents=0.0, scale=1.0),
    **{f"offset-1e{k}": dict(extents=10.0 ** k, scale=1.0) for k in range(2, 7)},
    **{f"scale-1e{k}": dict(extents=0.0, scale=10.0 ** k) for k in (-6, -3, 3, 6)},
}
"""The crack hunt's placements: offsets of 1e2 ... 1e6 *extents* (every coordinate moved by that
many times the placed mesh's largest bounding-box side: at 1e6 extents float32 keeps about 1/8
of the extent, so a mesh keeps only a handful of distinct coordinates per axis) and scales 1e-6
... 1e6. :data:`TRANSFORMS` (absolute offsets, the stability figures' four) is unchanged."""


def place(vertices, placement: str, *, lattice: bool = False, dtype=np.float32):
    """``vertices`` in a placement of :data:`PLACEMENTS`, rounded to ``dtype`` (float64 array).

    With ``lattice`` the vertices must be integers (a mesh on an integer lattice such as
    :func:`cad_mesh`'s) and the placement keeps them *exactly*: the scale is rounded to the
    nearest power of two ``u`` and the offset to a multiple of it, so lattice point k lands on
    ``offset + u k`` exactly and exact collinearity (a T-junction vertex on its split edge) and
    coplanarity survive. Raises ValueError when a placed lattice point is not representable in
    ``dtype`` (an offset of 1e6 extents needs a lattice at most 16 units across in float32)."""
    if placement not in PLACEMENTS:
        raise ValueError(f"placement={placement!r} is not one of {tuple(PLACEMENTS)}")
    v = np.asarray(vertices, np.float64)
    dtype = _dtype(dtype)
    p = PLACEMENTS[placement]
    if not lattice:
        scaled = v * p["scale"]
        span = float(np.ptp(scaled, axis=0).max()) if len(v) else 0.0
        return as_dtype(scaled + p["extents"] * span, dtype)
    if not np.array_equal(v, np.round(v)):
        raise ValueError("lattice=True needs integer vertex coordinates")
    u = 2.0 ** np.round(np.log2(p["scale"]))
    lo = v.min(axis=0) if len(v) else np.zeros(3)
    span = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    out = (np.round(p["extents"] * span) + (v - lo)) * u  # exact: integers below 2^53 times 2^e
    if not np.array_equal(as_dtype(out, dtype), out):
        raise ValueError(f"placement={placement!r}: a lattice {span:g} units across is not exact in "
                         f"{np.dtype(dtype).name} there (at most 2^{np.finfo(dtype).nmant + 1} "
                         "units from the origin)")
    return out


# ------------------------------------------------------------------------------ CAD-like meshes

CAD_FEATURES = ("face", "split", "sliver", "overlap", "duplicate", "zero-area")
"""Per-face labels of :func:`cad_mesh`: a plain face; one of the two halves of a face split at a
T-junction; the exactly degenerate sliver (three exactly collinear vertices) that closes it;
a coplanar overlapping triangle; a duplicated face (or its reversed copy); a zero-area triangle
with distinct vertices."""
CAD_FEATURE = {name: i for i, name in enumerate(CAD_FEATURES)}
LATTICE = 16  # a CAD mesh spans at most this many lattice units: exact in float32 at 1e6 extents


class CadMesh(NamedTuple):
    """A closed CAD-like mesh on the integer lattice [0, 16]^3 (see :func:`cad_mesh`)."""

    vertices: np.ndarray  # float64 [V, 3], integers
    faces: np.ndarray  # int64 [F, 3], outward-wound
    feature: np.ndarray  # int8 [F], index into CAD_FEATURES
    tjunctions: np.ndarray  # int64 [T, 3]: (A, B, M), vertex M exactly on the split edge A-B


def edge_balance(faces):
    """The directed edges whose uses do not cancel: int64 [E, 2] (a, b) with the number of faces
    using a -> b minus those using b -> a, int64 [E], both empty for a closed 2-chain (a mesh
    whose winding number is an integer off the surface: every closed manifold mesh, and also one
    with T-junctions closed by slivers, duplicated faces paired with reversed copies, ...)."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    sign = np.where(e[:, 0] < e[:, 1], 1, -1)
    key = np.sort(e, axis=1)
    u, inv = np.unique(key, axis=0, return_inverse=True)
    net = np.zeros(len(u), np.int64)
    np.add.at(net, inv.reshape(-1), sign)
    keep = net != 0
    return u.reshape(-1, 2)[keep], net[keep]


def _voxel_quads(occ, cell):
    """Boundary quads of a voxel set (bool [nx, ny, nz], cells ``cell`` units wide), each as four
    lattice corners counter-clockwise seen from outside."""
    quads = []
    pad = np.pad(occ, 1)
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        step = np.zeros(3, int)
        step[a] = 1
        for idx in zip(*np.nonzero(occ)):
            i = np.array(idx)
            for sgn in (1, -1):
                j = i + 1 + sgn * step
                if pad[tuple(j)]:
                    continue
                base = i.astype(float) * cell
                if sgn > 0:
                    base[a] += cell
                eb, ec = np.zeros(3), np.zeros(3)
                eb[b], ec[c] = cell, cell
                q = [base, base + eb, base + eb + ec, base + ec]  # e_b x e_c = +e_a
                quads.append(q if sgn > 0 else q[::-1])
    return quads


def cad_mesh(seed: int, *, cells=(2, 2, 1), tjunctions: int = 3, overlaps: int = 1,
             duplicates: int = 1, zero_area: int = 1, skew: bool = False) -> CadMesh:
    """A closed CAD-like mesh with the defects mesh exporters write, on the integer lattice.

    The solid is a random non-empty set of cubes 4 units wide on a grid of ``cells`` (at most
    4 x 4 x 4; a cube set's boundary is closed even where two cubes touch only along an edge),
    its square faces cut along a random diagonal. With ``skew`` the lattice is sheared (x += z,
    the grid then at most 2 cubes along x and z) so that faces are not all axis-aligned.
    Then, each keeping the surface a closed 2-chain (:func:`edge_balance` is empty):

    * ``tjunctions`` times: a face (b, a, d) is split at a lattice point m exactly on its edge
      (a midpoint, or a quarter point where the edge allows it) into (b, m, d) and (m, a, d), and
      the T-junction is closed by the exactly degenerate sliver (b, a, m): three exactly
      collinear vertices whose edges a-b, a-m, m-b meet the neighbour across a-b and both halves;
      later splits may split halves and slivers again (fans of slivers along one edge);
    * ``overlaps`` squares get both triangulations, the first one also reversed: coplanar
      triangles overlapping each other (net surface: one square);
    * ``duplicates`` faces appear three times, once reversed (net: once);
    * ``zero_area`` pairs of zero-area triangles with distinct vertices (a, m, b) and (b, m, a) on
      an edge a-b.

    Coordinates stay in [0, 16] (:data:`LATTICE`): exact in float32 under every placement of
    :data:`PLACEMENTS` with :func:`place` (``lattice=True``). Deterministic given the arguments.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed={seed!r} must be an integer")
    dims = tuple(int(c) for c in cells)
    if len(dims) != 3 or min(dims) < 1 or max(dims) > 4:
        raise ValueError(f"cells={cells!r} must be three integers in [1, 4]")
    if skew and (dims[0] > 2 or dims[2] > 2):
        raise ValueError(f"cells={cells!r}: with skew=True at most 2 cubes along x and z")
    for name, n in (("tjunctions", tjunctions), ("overlaps", overlaps), ("duplicates", duplicates),
                    ("zero_area", zero_area)):
        _count(name, n)
    rng = np.random.default_rng(seed)
    occ = rng.random(dims) < 0.7
    if not occ.any():
        occ[tuple(rng.integers(d) for d in dims)] = True
    quads = _voxel_quads(occ, 4)
    ids: dict = {}

    def vid(p):
        key = tuple(int(x) for x in p)
        if key not in ids:
            ids[key] = len(ids)
        return ids[key]

    faces, feature = [], []
    over = set(rng.choice(len(quads), size=min(overlaps, len(quads)), replace=False).tolist())
    for qi, q in enumerate(quads):
        i0, i1, i2, i3 = (vid(p) for p in q)
        d1 = [(i0, i1, i2), (i0, i2, i3)]
        d2 = [(i0, i1, i3), (i1, i2, i3)]
        if rng.random() < 0.5:
            d1, d2 = d2, d1
        if qi in over:
            faces += d1 + d2 + [t[::-1] for t in d1]
            feature += [CAD_FEATURE["overlap"]] * 6
        else:
            faces += d1
            feature += [CAD_FEATURE["face"]] * 2
    verts = [np.array(k, float) for k in ids]

    def point(p):
        if tuple(int(x) for x in p) not in ids:
            verts.append(np.asarray(p, float))
        return vid(p)

    tj = []
    for _ in range(tjunctions):
        cand = [i for i, k in enumerate(feature) if CAD_FEATURES[k] in ("face", "split", "sliver")]
        for _attempt in range(32):
            fi = cand[int(rng.integers(len(cand)))]
            e = int(rng.integers(3))
            tri = faces[fi]
            b, a, d = tri[e], tri[(e + 1) % 3], tri[(e + 2) % 3]
            pa, diff = verts[a], verts[b] - verts[a]
            steps = [s for s in (2, 4) if np.all(np.abs(diff) % s == 0) and np.any(diff)]
            if not steps:
                continue
            s = steps[int(rng.integers(len(steps)))]
            pm = pa + diff * int(rng.integers(1, s)) // s
            if not np.array_equal(pm, verts[d]):  # a sliver's third vertex may lie there already
                break
        else:
            continue
        m = point(pm)
        faces[fi] = (b, m, d)
        faces.append((m, a, d))
        faces.append((b, a, m))
        was = feature[fi]
        feature[fi] = was if CAD_FEATURES[was] == "sliver" else CAD_FEATURE["split"]
        feature += [was if CAD_FEATURES[was] == "sliver" else CAD_FEATURE["split"],
                    CAD_FEATURE["sliver"]]
        tj.append((a, b, m))
    plain = [i for i, k in enumerate(feature) if CAD_FEATURES[k] in ("face", "split")]
    for fi in rng.choice(plain, size=min(duplicates, len(plain)), replace=False):
        t = faces[int(fi)]
        faces += [t, t[::-1]]
        feature += [CAD_FEATURE["duplicate"]] * 2
    for _ in range(zero_area):
        t = faces[int(rng.choice(plain))]
        e = int(rng.integers(3))
        a, b = t[e], t[(e + 1) % 3]
        diff = verts[b] - verts[a]
        if not np.all(np.abs(diff) % 2 == 0):
            continue
        m = point(verts[a] + diff // 2)
        faces += [(a, m, b), (b, m, a)]
        feature += [CAD_FEATURE["zero-area"]] * 2
    v = np.array(verts, np.float64)
    if skew:
        v[:, 0] += v[:, 2]
    f = np.array(faces, np.int64)
    assert edge_balance(f)[0].size == 0, "cad_mesh built an open surface"
    return CadMesh(v, f, np.array(feature, np.int8), np.array(tj, np.int64).reshape(-1, 3))


def tjunction_rays(vertices, tjunctions, n: int, *, seed: int, origins, dtype=np.float32):
    """``n`` rays from inside a CAD mesh at its T-junctions (``tjunctions`` int64 [T, 3] rows
    (a, b, m) of :class:`CadMesh`, ``vertices`` placed), three families in turn (i % 3), each
    from an origin drawn from ``origins`` (interior points, e.g. :func:`interior_points`):

    0. "tjunction-vertex": aimed exactly at the T-junction vertex m (origin nudged by ulps so that
       origin + direction == m where float32 allows: :func:`exact_aim` reads it);
    1. "split-edge": aimed at a point of the split edge a-b (a lattice point of it where there is
       one between a, m and b: exactly on the edge; else the rounded point);
    2. "tjunction-near": aimed at m moved by -4 ... 4 ulps per coordinate, past the vertex (at
       m itself where that point is the origin).

    target: the T-junction vertex id m. tmin = 0, tmax = inf. Every ray starts inside, so every
    ray must hit."""
    v = np.asarray(vertices, np.float64)
    tj = np.asarray(tjunctions, np.int64).reshape(-1, 3)
    n = _count("n", n)
    dtype = _dtype(dtype)
    if n == 0 or tj.size == 0:
        return _empty()
    rng = np.random.default_rng(seed)
    o = as_dtype(np.asarray(origins, np.float64), dtype)
    o = o[rng.integers(len(o), size=n)]
    pick = tj[rng.integers(len(tj), size=n)]
    a, b, m = v[pick[:, 0]], v[pick[:, 1]], v[pick[:, 2]]
    fam = np.arange(n) % 3
    # a point of the edge: a + (b - a) * j / 8, j in 1..7 (exact where the placed lattice allows)
    j = rng.integers(1, 8, size=n)[:, None]
    on_edge = as_dtype(a + (b - a) * j / 8, dtype)
    ulp = np.spacing(np.abs(m).astype(dtype)).astype(np.float64)
    near = as_dtype(m + rng.integers(-4, 5, size=(n, 3)) * ulp, dtype)
    ov, dv = _aim(o, m, dtype, snap=True)
    oe, de = _aim(o, on_edge, dtype)
    on, dn = _aim(o, near, dtype)
    # where float32 is coarse (1e6 extents: an ulp is a lattice unit), a point a few ulps past the
    # vertex may be the origin itself: aim at the vertex instead of making a zero direction
    same = ~dn.any(axis=1)
    on[same], dn[same] = ov[same], dv[same]
    sel = lambda x, y, z: np.where((fam == 0)[:, None], x, np.where((fam == 1)[:, None], y, z))  # noqa: E731
    names = np.array([KIND["tjunction-vertex"], KIND["split-edge"], KIND["tjunction-near"]], np.int8)
    return _rays(sel(ov, oe, on), sel(dv, de, dn), names[fam], pick[:, 2], dtype=dtype)


# ------------------------------------------------------------------------------ fans and grids

def fan(center, rim):
    """The closed fan around ``center`` [3]: triangles (center, rim[i], rim[i + 1 mod m]) for
    rim [m, 3], m >= 3, as float64 [m, 3, 3], consistently oriented (triangle i and i + 1 share
    the edge center - rim[i + 1], used in opposite directions). ``tri[:, ::-1]`` is the other
    facing, ``np.roll(tri, r, axis=1)`` a rotation of every triangle's vertices. Whether the
    fan covers a neighbourhood of ``center`` seen along a ray (a vertex inside a surface) or
    folds over (a silhouette vertex) is up to ``rim``."""
    c = np.asarray(center, np.float64).reshape(3)
    r = np.asarray(rim, np.float64)
    if r.ndim != 2 or r.shape[1] != 3 or len(r) < 3:
        raise ValueError(f"rim must have shape [m, 3] with m >= 3, got {r.shape}")
    return np.stack([np.broadcast_to(c, r.shape), r, np.roll(r, -1, axis=0)], axis=1)


def axis_frame(direction):
    """(e1, e2, k): the unit vectors of the two axes after the dominant axis k of ``direction``
    [3] (e1 = e_{k+1}, e2 = e_{k+2}, right-handed with e_k), the plane a ray along it is
    sheared into."""
    k = int(np.argmax(np.abs(np.asarray(direction, np.float64))))
    e1, e2 = np.zeros(3), np.zeros(3)
    e1[(k + 1) % 3], e2[(k + 2) % 3] = 1.0, 1.0
    return e1, e2, k


def fan_covers(tri, direction) -> bool:
    """Whether the fan ``tri`` [m, 3, 3] (as :func:`fan` makes it: vertex 0 the centre, 1 and 2
    the rim) covers a neighbourhood of its centre seen along ``direction`` [3], float64: the
    rim's projections wind once around the centre with every angle between neighbouring spokes
    in (0, pi). Then exactly one triangle contains each point near the centre."""
    t = np.asarray(tri, np.float64)
    d = np.asarray(direction, np.float64)
    e1, e2, _ = axis_frame(d)
    rim = t[:, 1] - t[:, 0]
    rim = rim - np.outer(rim @ d / (d @ d), d)
    ang = np.arctan2(rim @ e2, rim @ e1)
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi])) % (2 * np.pi)
    return bool(np.all((gaps > 0) & (gaps < np.pi)) and abs(gaps.sum() - 2 * np.pi) < 1e-9)


class ConformanceSquare(NamedTuple):
    """A heightfield over the unit square and rays along +z through it (see
    :func:`conformance_square`). Every ray crosses the surface exactly once."""

    vertices: np.ndarray  # float64 [(cells + 1)^2, 3], float32 values
    faces: np.ndarray  # int64 [2 cells^2, 3]
    origins: np.ndarray  # float64 [pixels^2 + rest, 3], z = 0
    directions: np.ndarray  # float64 [.., 3], (0, 0, 1)
    kind: np.ndarray  # int8 [..]: 0 pixel centre, 1 grid vertex, 2 edge midpoint
    on_diagonal: np.ndarray  # bool [..]: exactly on a cell's diagonal


SQUARE_RAYS = ("pixel", "vertex", "edge")
"""The ray kinds of :class:`ConformanceSquare`, indexed by its ``kind``."""


def conformance_square(cells: int, pixels: int, *, seed: int, flat: bool = False) -> ConformanceSquare:
    """The single-hit conformance scene after the Vulkan CTS watertightness tests: the unit
    square cut into ``cells`` x ``cells`` cells, each split into two triangles along a diagonal
    drawn at random per cell, every vertex at a random depth z in [1, 2] (a float32 value; the
    grid coordinates k / cells are exact in float32 for cells a power of two, else rounded once),
    faces wound counter-clockwise seen from +z; rays from z = 0 along +z through the centres
    of ``pixels`` x ``pixels`` pixels (kind 0; where ``pixels`` is a multiple of ``cells`` many
    lie exactly on a cell's diagonal, ``on_diagonal``), then through every interior grid vertex
    (kind 1) and the midpoint of every interior grid edge (kind 2). With ``flat`` every vertex is
    at z = 1.5 (a grid of coplanar triangles). Every ray crosses the surface exactly once.
    Deterministic given the arguments."""
    cells, pixels = _count("cells", cells), _count("pixels", pixels)
    if cells < 1 or pixels < 1:
        raise ValueError(f"cells={cells} and pixels={pixels} must be >= 1")
    rng = np.random.default_rng(seed)
    g = as_dtype(np.arange(cells + 1) / cells)
    x, y = np.meshgrid(g, g, indexing="ij")
    z = np.full(x.shape, 1.5) if flat else as_dtype(rng.uniform(1, 2, x.shape))
    v = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    vid = np.arange((cells + 1) ** 2).reshape(cells + 1, cells + 1)
    i, j = (a.reshape(-1) for a in np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij"))
    p00, p10, p11, p01 = vid[i, j], vid[i + 1, j], vid[i + 1, j + 1], vid[i, j + 1]
    main = rng.random(len(i)) < 0.5  # diagonal p00-p11, else p10-p01
    faces = np.concatenate([np.where(main[:, None], np.stack([p00, p10, p11], 1), np.stack([p00, p10, p01], 1)),
                            np.where(main[:, None], np.stack([p00, p11, p01], 1), np.stack([p10, p11, p01], 1))])
    c = as_dtype((np.arange(pixels) + 0.5) / pixels)
    px, py = (a.reshape(-1) for a in np.meshgrid(c, c, indexing="ij"))
    inner = g[1:-1]
    vx, vy = (a.reshape(-1) for a in np.meshgrid(inner, inner, indexing="ij"))
    mid = as_dtype((g[:-1] + g[1:]) / 2)
    ex = np.concatenate([np.repeat(mid, len(inner)), np.tile(inner, len(mid))])
    ey = np.concatenate([np.tile(inner, len(mid)), np.repeat(mid, len(inner))])
    ox, oy = np.concatenate([px, vx, ex]), np.concatenate([py, vy, ey])
    kind = np.repeat(np.arange(3, dtype=np.int8), [len(px), len(vx), len(ex)])
    # a point on the diagonal of its cell (float64: exact for these float32 values)
    ci = np.clip(np.searchsorted(g, ox, side="right") - 1, 0, cells - 1)
    cj = np.clip(np.searchsorted(g, oy, side="right") - 1, 0, cells - 1)
    m = main.reshape(cells, cells)[ci, cj]
    a, b = np.where(m, vid[ci, cj], vid[ci + 1, cj]), np.where(m, vid[ci + 1, cj + 1], vid[ci, cj + 1])
    ux, uy = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1]
    on_diag = ux * (oy - v[a, 1]) - uy * (ox - v[a, 0]) == 0
    o = np.stack([ox, oy, np.zeros_like(ox)], axis=1)
    d = np.broadcast_to(np.array([0.0, 0.0, 1.0]), o.shape).copy()
    return ConformanceSquare(v, faces.astype(np.int64), o, d, kind, on_diag & (kind == 0))
