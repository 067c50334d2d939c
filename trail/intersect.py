"""The one ray-box and ray-triangle code path that every traversal and the brute force use.

Everything here is elementwise: a point or a vector is a tuple of three coordinate arrays
(:data:`Vec`), a triangle three such vertices, and every array of a call broadcasts against every
other. The same function therefore serves one ray against the K slots of a node or the K
triangles of a leaf (ray fields of shape [], coordinates [K]: the one-ray kernels of
:mod:`trail.restart` and :mod:`trail.full_stack`, and the brute force), and a pool of lanes
against one slot or one triangle each (every field [lanes]: :mod:`trail.pool`). One formula,
one order of operations, so both return the same bits. The array-shaped entry points
(:func:`box_entry`, :func:`triangles`, :func:`test_leaf`) take [K, 3] boxes and [K, 3, 3]
triangles and split them into coordinates. A miss is t = +inf inside; the public boundary
turns it into prim = -1.

Rounding is named where it is handled:
- the slab test's far distance is scaled by ``1 + 2 gamma(3)`` (Ize, JCGT 2013) so that a box
  is never missed because of rounding in the slab distances;
- the cull bound used against the best hit is scaled the same way, so a child that contains
  the current best hit is never culled by it (the restart trail's counters stay valid when hits
  lie on box faces: a shrinking ray removes children only from the far end);
- a triangle hit's distance is never below the entry distance of the triangle's own bounding box
  as :func:`slab` computes it (:func:`clamp_to_entry`), so the cull test is conservative with
  respect to the triangle test by construction, whatever the triangle test's error (the
  ``2 gamma(3)`` slack alone is not enough: on axis-aligned geometry Woop's T / det was up to
  ~1e-3 relative below the entry);
- the watertight test takes t from the plane through the triangle's own edges
  (:func:`plane_distance`), whose error does not grow with the triangle's size over the hit
  distance as T / det's does; where that plane is degenerate (not finite: a zero-area sliver
  with exactly parallel edges, as closes a T-junction; or outside the vertex depths) it takes
  Woop's sheared t (:func:`sheared_distance`), a convex combination of the vertex depths,
  finite wherever the inside test says hit (:func:`hit_distance`), so the inside test's
  watertightness is never lost to the distance;
- an edge function that comes out exactly zero is recomputed with its sign exact, in float32
  without x64 (:func:`edges_exact`: Veltkamp's splitting and Dekker's error-free products; below
  their range, as tiny direction components make it, from the edge's coordinates scaled by
  powers of two);
  one that is exactly zero then (the ray meets the edge's line) gets the sign of a tie rule
  (:func:`edge_sign`), the same for every triangle around the edge, so a ray through a shared
  edge or vertex is accepted by exactly one triangle around it (docs/watertightness.md);
- a hit at t = -0.0 is reported as +0.0, so ties at t = 0 (rays starting on a surface) give the
  same bits whatever order a traversal meets the tied triangles in;
- every product that feeds an add goes through :func:`rounded`, so no program contracts it
  into an FMA (F, R(k), the pool and the brute force are different XLA programs).
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import lanes

WATERTIGHT, MOLLER_TRUMBORE = "watertight", "moller-trumbore"
INTERSECTORS = (WATERTIGHT, MOLLER_TRUMBORE)

Vec = Tuple[jax.Array, jax.Array, jax.Array]
"""x, y, z: three arrays of one shape (or broadcastable shapes)."""


def gamma(n: int, dtype) -> float:
    eps = float(np.finfo(dtype).eps) / 2  # unit roundoff
    return n * eps / (1 - n * eps)


def vec(a) -> Vec:
    """The coordinates of an array [..., 3] (a tuple is returned as it is)."""
    if isinstance(a, tuple):
        return a
    return a[..., 0], a[..., 1], a[..., 2]


def vertices(tri) -> Tuple[Vec, Vec, Vec]:
    """The three vertices of triangles [..., 3, 3] (vertex, axis) as coordinate tuples."""
    return vec(tri[..., 0, :]), vec(tri[..., 1, :]), vec(tri[..., 2, :])


class Ray(NamedTuple):
    """One ray (or one per lane: every field of one shape) with everything the tests precompute
    from it. The same Ray feeds every test of every re-descent, so restarts see bit-identical
    child orders and hit decisions."""

    org: Vec
    dir: Vec
    inv: Vec  # 1/dir (+-inf for a zero component)
    tmin: jax.Array
    tmax: jax.Array  # -inf for an invalid ray: nothing is ever hit
    zero: jax.Array  # unsigned 0 for a valid ray: the operand of the rounding barrier
    one: jax.Array  # 1.0 in the ray's dtype, from zero at run time: the operand of :func:`trail.lanes.keep`
    # watertight shear (Woop, Benthin, Wald 2013): axis permutation and shear constants
    kx: jax.Array
    ky: jax.Array
    kz: jax.Array
    sx: jax.Array
    sy: jax.Array
    sz: jax.Array

    @property
    def dtype(self):
        return self.tmin.dtype


def _order_key(x):
    """An integer that orders non-NaN floats as their values do, -0 and +0 equal, subnormals
    included: XLA's CPU backend reads subnormal floats as zero (denormals-are-zero), so a float
    comparison would call tmin = 1e-45 > tmax = 0 an interval [0, 0]."""
    it = jnp.int64 if x.dtype == jnp.float64 else jnp.int32
    i = jax.lax.bitcast_convert_type(x, it)
    mag = i & jnp.asarray(jnp.iinfo(it).max, it)
    return jnp.where(i < 0, -mag, mag)


def _dominant(a: Vec):
    """The first axis of largest |a| (numpy's argmax rule): 0, 1 or 2, int32."""
    x, y, z = (jnp.abs(c) for c in a)
    return jnp.where((x >= y) & (x >= z), 0, jnp.where(y >= z, 1, 2)).astype(jnp.int32)


def make_ray(org, dir, tmin, tmax) -> Ray:
    """Precompute one ray (or one per lane). ``org``, ``dir``: [..., 3] arrays or :data:`Vec`
    tuples. A ray with a NaN or inf component, a zero direction, a NaN tmin/tmax or
    tmin > tmax is invalid: its tmax becomes -inf and every test misses."""
    org, dir = vec(org), vec(dir)
    dt = org[0].dtype
    tmin, tmax = jnp.asarray(tmin, dt), jnp.asarray(tmax, dt)
    finite = jnp.isfinite(org[0]) & jnp.isfinite(org[1]) & jnp.isfinite(org[2])
    finite = finite & jnp.isfinite(dir[0]) & jnp.isfinite(dir[1]) & jnp.isfinite(dir[2])
    finite = finite & ((dir[0] != 0) | (dir[1] != 0) | (dir[2] != 0))
    valid = finite & ~jnp.isnan(tmin) & ~jnp.isnan(tmax) & (_order_key(tmin) <= _order_key(tmax))
    utype = jnp.uint64 if dt == jnp.float64 else jnp.uint32
    zero = (~valid).astype(utype)
    one = (zero | 1).astype(dt)
    valid = lanes.keep(valid, one)  # read by every field below
    tmax = jnp.where(valid, tmax, -jnp.inf).astype(dt)
    tmin = jnp.where(valid, tmin, jnp.inf).astype(dt)
    safe = tuple(jnp.where(valid, c, jnp.ones_like(c)) for c in dir)
    inv = tuple(1.0 / c for c in safe)  # exact +-inf for +-0 components
    kz = lanes.keep(_dominant(safe), one, small=True)
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dz = pick(safe, kz)
    # keep the winding: swap kx, ky when the dominant component is negative
    kx, ky = jnp.where(dz < 0, ky, kx), jnp.where(dz < 0, kx, ky)
    sx = pick(safe, kx) / dz
    sy = pick(safe, ky) / dz
    sz = jnp.asarray(1.0, dt) / dz
    return Ray(org, dir, inv, tmin, tmax, zero, one, kx, ky, kz, sx, sy, sz)


def rounded(x, zero):
    """x, with the compiler forbidden to fuse it into a following add (no FMA contraction).

    XLA's CPU backend lets LLVM contract a*b+c into an FMA wherever it likes, and it likes
    different places in different programs: F, R(k) and the brute force would then disagree
    in the last bit. OR-ing the bits with a runtime zero (``Ray.zero``, 0 for every valid ray;
    an invalid ray hits nothing whatever its arithmetic) is an integer operation the compiler
    cannot see through, so every product is rounded on its own, in every program."""
    bits = jax.lax.bitcast_convert_type(x, zero.dtype)
    return jax.lax.bitcast_convert_type(bits | zero, x.dtype)


def pick(a: Vec, k):
    """a[k] for a per-ray axis k in {0, 1, 2}, by selects (a gather under vmap is several times
    slower on XLA's CPU backend; the same values either way)."""
    return jnp.where(k == 0, a[0], jnp.where(k == 1, a[1], a[2]))


def cull_bound(t_best, zero):
    """The largest entry distance a child may have and still be entered, given the best hit.
    Conservative by 2 gamma(3) relative (and equal to t_best for t_best = +-inf)."""
    g = gamma(3, t_best.dtype)
    return t_best + rounded(jnp.abs(t_best) * (2 * g), zero)


def _entry(ray: Ray, near: Vec):
    """max over the axes of (near plane - org) / dir, a NaN (0 * inf: a zero direction
    component with the origin on the plane) read as -inf."""
    tn = [(near[a] - ray.org[a]) * ray.inv[a] for a in range(3)]
    tn = [jnp.where(jnp.isnan(t), -jnp.inf, t) for t in tn]
    return jnp.maximum(jnp.maximum(tn[0], tn[1]), tn[2])


def slab(ray: Ray, lo: Vec, hi: Vec, bound):
    """Slab test of the ray against boxes lo/hi (coordinate tuples; EMPTY slots: lo=+inf,
    hi=-inf). Returns (t_entry, hit), elementwise: ``t_entry`` is the ray's entry distance
    clamped to tmin, the key children are ordered by; ``hit`` says the box overlaps
    [tmin, bound] (``bound``: :func:`cull_bound` of the best hit so far, one per ray). Near/far
    planes are picked by the direction's sign, never by min/max, so an EMPTY box can never
    produce t_near <= t_far; a zero direction component (inv = +-inf) with the origin on a slab
    plane gives NaN, which is read as "inside that slab"."""
    neg = [jnp.signbit(d) for d in ray.dir]
    near = tuple(jnp.where(neg[a], hi[a], lo[a]) for a in range(3))
    far = [(jnp.where(neg[a], lo[a], hi[a]) - ray.org[a]) * ray.inv[a] for a in range(3)]
    far = [jnp.where(jnp.isnan(t), jnp.inf, t) for t in far]
    t_near = _entry(ray, near)
    t_far = jnp.minimum(jnp.minimum(far[0], far[1]), far[2])
    t_far = t_far + rounded(jnp.abs(t_far) * (2 * gamma(3, t_far.dtype)), ray.zero)
    t_entry = jnp.maximum(t_near, ray.tmin)
    hit = (t_entry <= t_far) & (t_entry <= bound) & (t_far >= ray.tmin)
    return t_entry, hit


def box_entry(ray: Ray, lo, hi, t_best):
    """:func:`slab` for boxes given as arrays lo/hi [..., 3], against the best hit ``t_best``."""
    return slab(ray, vec(lo), vec(hi), cull_bound(t_best, ray.zero))


def _edge(ax, ay, bx, by, zero):
    return rounded(ax * by, zero) - rounded(ay * bx, zero)


class _Format(NamedTuple):
    sigma: float  # Veltkamp's splitting constant 2^ceil(p/2) + 1 (p: significand bits)
    tiny: float  # 2^(emin + 2p + 3): a product at least this large has a normal rounding error


_FORMATS = {
    np.dtype(np.float32): _Format(2.0 ** 12 + 1, 2.0 ** -75),
    np.dtype(np.float64): _Format(2.0 ** 27 + 1, 2.0 ** -913),
}


def _format(dtype) -> _Format:
    return _FORMATS[np.dtype(dtype)]


def _split(a, zero):
    """Veltkamp's splitting: a = hi + lo exactly, hi with at most ceil(p/2) significant bits and
    |lo| <= ulp(hi) / 2 (|a| well inside the range: sigma * a must not overflow). The product
    sigma * a goes through :func:`rounded` (contracted into an FMA with the subtraction that
    follows, it would give 2^ceil(p/2) * a and break the split), and so does c - a (so that no
    algebraic simplification can fold c - (c - a) into a)."""
    f = _format(a.dtype)
    c = rounded(jnp.asarray(f.sigma, a.dtype) * a, zero)
    hi = c - rounded(c - a, zero)
    return hi, a - hi


class _Parts(NamedTuple):
    """A number and its Veltkamp halves."""

    s: jax.Array
    hi: jax.Array
    lo: jax.Array


def _parts(x, zero) -> _Parts:
    hi, lo = _split(x, zero)
    return _Parts(x, hi, lo)


def _product(a: _Parts, b: _Parts, zero):
    """Dekker's error-free product of two split numbers: (p, e), p = fl(a.s * b.s), p + e exact.
    The partial products are exact, so only p needs the rounding barrier."""
    p = rounded(a.s * b.s, zero)
    return p, ((a.hi * b.hi - p) + a.hi * b.lo + a.lo * b.hi) + a.lo * b.lo


def two_product(a, b, zero):
    """Error-free product (Dekker 1971): ``(p, e)`` with ``p = fl(a * b)`` and ``p + e = a * b``
    exactly, in the working precision and without FMA. Exact when |p| is 0 or at least the
    format's ``tiny`` (2^-75 in float32: then every partial product and ``e`` are normal numbers,
    so flush-to-zero, which XLA's CPU backend uses, cannot bite) and |a|, |b| < 2^115 (float32;
    so that Veltkamp's sigma * a does not overflow)."""
    return _product(_parts(a, zero), _parts(b, zero), zero)


def edges_exact(x, y, zero):
    """The three watertight edge functions of sheared vertices A, B, C with exact signs, in the
    working precision (float32 without x64): x = (x_A, x_B, x_C), y = (y_A, y_B, y_C) (tuples of
    arrays, or arrays [..., 3] with the vertex in the last axis) give (U, V, W),
    U = x_C y_B - y_C x_B, V = x_A y_C - y_A x_C, W = x_B y_A - y_B x_A.

    Each coordinate is split once (Veltkamp) and every product is made error-free (Dekker 1971):
    ``p1 + e1 = x_i y_j``, ``p2 + e2 = y_i x_j`` exactly. If p1 != p2, p1 - p2 has the exact sign
    (rounding, flush-to-zero included, is monotone: fl(a) > fl(b) implies a > b); if p1 == p2, the
    determinant is exactly e1 - e2, and its rounding keeps the sign. The two triangles sharing an
    edge compute exactly opposite values for it.

    Range. Exact when the two products of an edge differ in float, or are equal and at least the
    format's ``tiny`` in magnitude (2^-75 ~ 2.6e-23 in float32: sheared coordinates, i.e. distances
    from the ray, above ~5e-12 when of similar size; a scene scaled by 1e-6 is well inside), or
    both have a zero factor (exactly 0), and no coordinate exceeds 2^115. Where the equal products
    lie below ``tiny`` (sheared coordinates made tiny by a direction component of 1e-30, or a tiny
    scene; also where different products have a difference below float32's normal range, 2^-126,
    which XLA's CPU backend flushes to zero), the sign is taken again from the edge's two x
    coordinates and two y coordinates each scaled by a power of two that brings the pair's larger
    magnitude into [1, 2)
    (:func:`_scaled_sign`; exact, and the same for both triangles of the edge), and the value is
    then +-the smallest normal number: only its sign is meant. That work runs only on the rare
    rays that need it (:func:`trail.lanes.only_where`). What is left undecided (a zero result):
    an edge one of whose end points is, on both axes, below 2^-75 of the other's coordinates
    without being 0 (a vertex 1e-23 of the edge's length from the ray), a coordinate that is
    itself subnormal (read as zero by XLA's CPU backend), one above 2^115. Zero is the
    conservative answer of the watertight test (the ray counts as on the edge), never a wrong
    sign: the sign of the result is the exact sign or zero, always.
    """
    x, y = vec(x), vec(y)
    px = [_parts(c, zero) for c in x]
    py = [_parts(c, zero) for c in y]
    A, B, C = 0, 1, 2
    pairs = ((C, B), (A, C), (B, A))
    got = [_det_parts(px[i], py[j], py[i], px[j], zero) for i, j in pairs]
    # below the range (equal products under ``tiny``, most often sheared coordinates made tiny
    # by a tiny direction component): the sign again from the pair scaled up by powers of two,
    # on the rare rays that need it (a pool-level cond, as for the fallback itself)
    low = [lo for _, _, lo in got]
    need = functools.reduce(jnp.logical_or, [jnp.any(lo) for lo in low])

    def scaled(x, y, zero):
        return [_scaled_sign(x[i], x[j], y[i], y[j], zero) for i, j in pairs]

    def skip(x, y, zero):
        return [jnp.zeros_like(x[0]) for _ in pairs]

    signs = lanes.only_where(scaled, skip, need, x, y, zero, bucket=None)
    return tuple(jnp.where(exact, val, jnp.where(lo, sg, jnp.zeros_like(val)))
                 for (val, exact, lo), sg in zip(got, signs))


def _det_parts(a: _Parts, b: _Parts, c: _Parts, d: _Parts, zero):
    """a b - c d from split numbers: (value, exact, low). ``exact``: the value's sign is the
    exact sign (p1 != p2, or equal products of at least ``tiny``: then the value is the exact
    e1 - e2; or both products have a zero factor: exactly 0); ``low``: not exact because the
    equal products lie below ``tiny`` (p1 = p2 = 0 from nonzero factors too: they may have been
    flushed), or because different products have a difference below the normal range (flushed
    to 0): the cases a power-of-two scaling repairs. Neither: a split overflowed (NaN)."""
    tiny = jnp.asarray(_format(a.s.dtype).tiny, a.s.dtype)
    p1, e1 = _product(a, b, zero)
    p2, e2 = _product(c, d, zero)
    val = jnp.where(p1 == p2, e1 - e2, p1 - p2)
    ok = ~jnp.isnan(val)  # NaN: a split overflowed
    # a product with a zero factor is exactly 0 (no flush): two of them give exactly 0
    zeros = ((a.s == 0) | (b.s == 0)) & ((c.s == 0) | (d.s == 0))
    # p1 != p2 whose difference is below the normal range reads 0 (flushed): low as well
    low = ok & ~zeros & jnp.where(p1 == p2, jnp.abs(p1) < tiny, val == 0)
    return val, ok & ~low, low


def _scale_up(m):
    """A power of two 2^k, k >= 0, with m 2^k in [1, 2) for a normal m in (0, 1), 1 for m >= 1,
    2^(bias - 1) for 0 and subnormals (m >= 0, one float dtype). From the exponent bits:
    multiplying by it is exact on normal numbers, and it depends on m's bits alone."""
    it, mant, bias = (jnp.int64, 52, 1023) if m.dtype == jnp.float64 else (jnp.int32, 23, 127)
    e = (jax.lax.bitcast_convert_type(m, it) >> mant) & (2 * bias + 1)
    e = jnp.clip(e, 1, bias)
    return jax.lax.bitcast_convert_type(((2 * bias - e) << mant).astype(it), m.dtype)


def _scaled_sign(xi, xj, yi, yj, zero):
    """The sign of xi yj - yi xj where its products lie below the exact range, as +-the smallest
    normal number (0 where it is still undecided): the x pair scaled by 2^kx and the y pair by
    2^ky, powers of two that bring each pair's larger magnitude into [1, 2) (exact; the sign of
    the determinant is unchanged, and the factors depend on the unordered pair, so the two
    triangles sharing the edge compute exactly opposite values). The magnitude is not the
    determinant's: only its sign is used (and the smallest normal number leaves det = U + V + W
    and the barycentrics of any triangle with a larger edge function unchanged)."""
    fx = _scale_up(jnp.maximum(jnp.abs(xi), jnp.abs(xj)))
    fy = _scale_up(jnp.maximum(jnp.abs(yi), jnp.abs(yj)))
    a, b, c, d = (_parts(rounded(v * f, zero), zero) for v, f in ((xi, fx), (yj, fy), (yi, fy), (xj, fx)))
    val, exact, _ = _det_parts(a, b, c, d, zero)
    smallest = jnp.asarray(np.finfo(np.dtype(xi.dtype)).tiny, xi.dtype)
    sign = jnp.where(val > 0, smallest, jnp.where(val < 0, -smallest, jnp.zeros_like(val)))
    return jnp.where(exact, sign, jnp.zeros_like(val))


def edge_exact(ax, ay, bx, by, zero):
    """``ax * by - ay * bx`` with its sign exact (or zero where that cannot be guaranteed): edge
    W of :func:`edges_exact` on the triangle (a, b, origin), negated; the same arithmetic as the
    triangle test's. Arrays of one float dtype, same shape."""
    o = jnp.zeros_like(ax)
    return -edges_exact((ax, bx, o), (ay, by, o), zero)[2]


def _cross(a: Vec, b: Vec, zero) -> Vec:
    r = lambda x: rounded(x, zero)  # noqa: E731
    return (r(a[1] * b[2]) - r(a[2] * b[1]),
            r(a[2] * b[0]) - r(a[0] * b[2]),
            r(a[0] * b[1]) - r(a[1] * b[0]))


def _dot(a: Vec, b: Vec, zero):
    p = [rounded(a[i] * b[i], zero) for i in range(3)]
    return (p[0] + p[1]) + p[2]


class Sheared(NamedTuple):
    """A triangle in the ray's sheared frame (Woop et al.): per vertex A, B, C the translated
    coordinates ``rel`` (v - org), the sheared ``x``, ``y`` (the ray is the frame's z axis) and
    the ``depth`` z = s_z (v - org)_kz, the t at which the ray reaches that vertex's depth."""

    rel: Tuple[Vec, Vec, Vec]
    x: Vec  # (x_A, x_B, x_C)
    y: Vec
    depth: Vec


def shear(ray: Ray, tri: Tuple[Vec, Vec, Vec]) -> Sheared:
    """Translate and shear the vertices of ``tri`` (three :data:`Vec`) into the ray's frame."""
    z = ray.zero
    rel = tuple(tuple(v[a] - ray.org[a] for a in range(3)) for v in tri)
    az = [pick(r, ray.kz) for r in rel]
    x = tuple(pick(r, ray.kx) - rounded(ray.sx * az[i], z) for i, r in enumerate(rel))
    y = tuple(pick(r, ray.ky) - rounded(ray.sy * az[i], z) for i, r in enumerate(rel))
    depth = tuple(rounded(ray.sz * a, z) for a in az)
    return Sheared(rel, x, y, depth)


def edges(s: Sheared, zero):
    """The watertight edge functions (U, V, W) = (C x B, A x C, B x A) of the sheared vertices,
    in the working precision: a nonzero value has the exact sign (see :func:`edges_exact`)."""
    A, B, C = 0, 1, 2
    return (_edge(s.x[C], s.y[C], s.x[B], s.y[B], zero),
            _edge(s.x[A], s.y[A], s.x[C], s.y[C], zero),
            _edge(s.x[B], s.y[B], s.x[A], s.y[A], zero))


def any_zero(U, V, W):
    """Where an edge function is exactly zero: only there do :func:`exact_edges` change anything."""
    return (U == 0) | (V == 0) | (W == 0)


def exact_edges(s: Sheared, U, V, W, zero):
    """(U, V, W, inside) where some edge function is exactly zero: the edge functions with exact
    signs, and the inside test with the tie rule (:func:`inside_once`).

    The exact signs: in float64 when the vertices are float32 and x64 is enabled (the products
    of two float32 numbers are exact in float64; then all three edge functions of a triangle
    with a zero one are taken from float64, and the inside test from the float64 values, which
    the cast back to float32 could flush to zero), otherwise in the working precision by
    :func:`edges_exact` (each exactly-zero one recomputed). Every nonzero edge function already
    has the exact sign of the determinant of the sheared float vertices (rounding is monotone,
    and flushing to zero gives zero, not a wrong sign), so afterwards every sign is exact: the
    inside test is that of the sheared float vertices in exact arithmetic."""
    dt = s.x[0].dtype
    if dt == jnp.float32 and jax.config.jax_enable_x64:
        x = tuple(c.astype(jnp.float64) for c in s.x)
        y = tuple(c.astype(jnp.float64) for c in s.y)
        E64 = edges(Sheared(s.rel, x, y, s.depth), zero.astype(jnp.uint64))
        zero_here = any_zero(U, V, W)
        hit = jnp.where(zero_here, inside_once(*E64, x, y), _inside(U, V, W))
        U, V, W = (jnp.where(zero_here, E.astype(dt), E32) for E, E32 in zip(E64, (U, V, W)))
        return U, V, W, hit
    exact = edges_exact(s.x, s.y, zero)
    U, V, W = (jnp.where(E == 0, Ex, E) for E, Ex in zip((U, V, W), exact))
    return U, V, W, inside_once(U, V, W, s.x, s.y)


def edge_sign(E, ax, ay, bx, by):
    """The sign the watertight inside test gives the directed sheared edge a -> b: +1 or -1,
    or 0 for a degenerate edge (a == b). Elementwise over arrays of one shape.

    ``E``: the edge function ``ax * by - ay * bx`` with its exact sign (E(0) below, as
    :func:`_edge` computes it and the exact fallback corrects it); ``ax, ay, bx, by``: the
    edge's sheared end points (the ray pierces the sheared plane at the origin).

    Where E != 0 the answer is sign(E). Where E == 0 (the ray meets the edge's line) it is the
    sign the edge function takes at the point p = (eps, eps^2) for eps -> 0+ (Simulation of
    Simplicity, Edelsbrunner and Muecke 1990; a top-left rule): E(p) = (a - p) x (b - p)
    = E(0) + (b - a) x p = (bx - ax) eps^2 - (by - ay) eps, so -1 if ay < by, +1 if ay > by,
    and for a horizontal edge (ay == by) the sign of bx - ax. The coordinates are compared
    directly (a difference could round to 0). The answer depends on the edge's end points and
    their order only, so it flips with the edge's direction (edge_sign(-E, b, a) =
    -edge_sign(E, a, b)) and is the same for every triangle, facing and vertex rotation; every
    triangle decides for the same moved ray, which passes through the interior of exactly one
    triangle of a fan. For a == b the edge function is 0 at every point: the triangle then has
    det = 0 (its projection has no interior) and is not hit."""
    tie = jnp.where(ay < by, -1, jnp.where(ay > by, 1,
                    jnp.where(bx > ax, 1, jnp.where(bx < ax, -1, 0))))
    return jnp.where(E > 0, 1, jnp.where(E < 0, -1, tie)).astype(jnp.int8)


def inside_once(U, V, W, x, y):
    """The watertight inside test with the tie rule: whether all three edge signs of
    :func:`edge_sign` agree (and none is 0). U, V, W with exact signs (U = C x B, V = A x C,
    W = B x A, as :func:`edges` computes them); x, y: the sheared vertices (x_A, x_B, x_C),
    (y_A, y_B, y_C)."""
    A, B, C = 0, 1, 2
    sU = edge_sign(U, x[C], y[C], x[B], y[B])
    sV = edge_sign(V, x[A], y[A], x[C], y[C])
    sW = edge_sign(W, x[B], y[B], x[A], y[A])
    return (sU == sV) & (sV == sW) & (sU != 0)


def _inside(U, V, W):
    """The inside test where no edge function is zero (then :func:`inside_once`'s answer, at
    a fraction of its cost): no two edge functions of opposite signs."""
    return ~(((U < 0) | (V < 0) | (W < 0)) & ((U > 0) | (V > 0) | (W > 0)))


def watertight_finish(ray: Ray, tri, s: Sheared, U, V, W, hit):
    """(t, u, v) of the watertight test from its edge functions and inside decision ``hit``
    (see :func:`triangles_watertight`)."""
    z = ray.zero
    det = (U + V) + W
    rcp = 1.0 / jnp.where(det == 0, jnp.ones_like(det), det)
    t = hit_distance(plane_distance(ray, tri, s.rel), sheared_distance(s.depth, U, V, W, rcp, z),
                     s.depth, z)
    return _finish(ray, s.rel, t, hit & (det != 0)), V * rcp, W * rcp


def triangles_watertight(ray: Ray, tri):
    """Watertight ray-triangle test (Woop, Benthin, Wald, JCGT 2013) against the triangles
    ``tri`` (three :data:`Vec`, or an array [K, 3, 3]; or a list of such, tested together).

    Returns (t, u, v) (a list of them for a list), t = +inf where there is no hit in
    [tmin, tmax] (t as :func:`_finish` leaves it: clamped to the triangle's box entry, +0.0 for
    zero). Barycentrics follow Embree: hit point = (1-u-v) v0 + u v1 + v v2. A triangle whose
    edge functions all vanish (det = 0: degenerate or seen edge-on) is never hit; one that the
    inside test hits always gets a finite t (:func:`hit_distance`), zero-area slivers included.

    An edge function that is exactly zero is recomputed with its exact sign
    (:func:`exact_edges`); only the rays (lanes) with such an edge pay for it
    (:func:`trail.lanes.only_where`). Two triangles sharing an edge compute its edge function
    from the same two sheared vertices with opposite signs (or both zero), so the sheared mesh
    has no cracks.

    An edge function that is still zero (the ray meets the edge's line exactly) takes the sign
    :func:`edge_sign` gives it, a function of the edge's two sheared endpoints alone: the sign
    at a point infinitesimally off the ray's pierce point, the same point for every triangle.
    So a ray exactly through a shared edge hits exactly one of its two triangles, and one
    through a shared vertex exactly one triangle of the fan around it, for both facings and
    every rotation of the vertices (docs/watertightness.md states what is guaranteed where).
    Only the inside decision uses those signs: U, V, W, hence det, the barycentrics (0 on an
    edge) and t, are the exact values. The tie work runs only where an edge function is
    exactly zero (the exact fallback's branch); elsewhere the inside test is unchanged."""
    many = isinstance(tri, list)
    tris = [t if isinstance(t, tuple) else vertices(t) for t in (tri if many else [tri])]
    # the edge functions, each computed once: read by the inside test, det, t, u and v (see
    # trail.lanes.keep)
    sh = [shear(ray, t) for t in tris]
    E = [tuple(lanes.keep(e, ray.one) for e in edges(s, ray.zero)) for s in sh]
    need = functools.reduce(jnp.logical_or, [jnp.any(any_zero(*e)) for e in E])

    def exact(tris, ray, E):
        # from the vertices and the ray (already in memory), not from the sheared values: what
        # crosses the cond is stored, and the shear is cheap to redo
        return [exact_edges(shear(ray, t), *e, ray.zero) for t, e in zip(tris, E)]

    def plain(tris, ray, E):
        return [(*e, _inside(*e)) for e in E]

    E = lanes.only_where(exact, plain, need, tris, ray, E,
                         bucket=None)  # a pool-level cond: none, or every lane
    out = [watertight_finish(ray, t, s, *e) for t, s, e in zip(tris, sh, E)]
    return out if many else out[0]


# Past this many units of roundoff times the largest vertex depth, the plane form's t lies
# outside what any point of the triangle can have: the plane is ill-conditioned (a sliver that
# is not exactly degenerate in 3D) and Woop's sheared t, whose error is a few such units, is taken.
_DEPTH_SLACK = 64


def sheared_distance(depth, U, V, W, rcp, zero):
    """Woop et al.'s t from the sheared vertex depths: (U z_A + V z_B + W z_C) / det, computed as
    the combination w_A z_A + w_B z_B + w_C z_C with weights w = U / det, V / det, W / det (the
    same ``rcp`` = 1 / det as the barycentrics); ``depth`` = (z_A, z_B, z_C) (or an array with
    the vertex in its last axis) holds z_i = fl(s_z (v_i - o)_kz), s_z = 1 / d_kz (kz the ray's
    dominant axis): the t at which the ray reaches vertex i's depth. ``zero``: :attr:`Ray.zero`.

    Why it is finite and safe wherever the inside test says hit. There U, V, W have one sign and
    det = U + V + W != 0, so in exact arithmetic the weights lie in [0, 1] and sum to 1: t is a
    convex combination of the vertices' depths, min z_i <= t <= max z_i. In float, det has at
    most two roundings and each weight one more plus rcp's, so 0 <= w_i <= 1 + 5 eps and
    sum w_i <= 1 + 8 eps: |t| <= (1 + 10 eps) max |z_i| (the three products and two sums add
    one rounding each). So t is finite whenever the depths are (never U z, which can overflow on
    tiny directions, is formed), it is positive when every vertex is ahead of the origin, and
    its error is a few eps times max |z_i|, whatever the triangle's shape: a triangle of zero
    area in 3D (a T-junction sliver, whose plane form is 0 / 0) gets the depth of a point of its
    segment. Products go through :func:`rounded`, so every program computes the same bits."""
    depth = vec(depth)
    w = [rounded(E * rcp, zero) for E in (U, V, W)]
    p = [rounded(w[i] * depth[i], zero) for i in range(3)]
    return (p[0] + p[1]) + p[2]


def hit_distance(t_plane, t_sheared, depth: Vec, zero):
    """The watertight test's t: the plane form (:func:`plane_distance`, a few ulps of t) unless
    it is degenerate, i.e. not finite (dot(Ng, d) = 0: a sliver whose 3D edges are parallel) or
    outside the vertex depths [min z_i, max z_i] by more than ``_DEPTH_SLACK`` eps max |z_i|
    (an ill-conditioned plane: no point of the triangle has that t, and the sheared t's error is
    a few eps max |z_i|); then Woop's sheared t (:func:`sheared_distance`), which is finite and
    within the depths wherever the inside test says hit. Both are then clamped to the triangle's
    box entry by :func:`_finish` (:func:`clamp_to_entry`), which keeps the cull test
    conservative for any finite t. ``depth``: (z_A, z_B, z_C) as :func:`sheared_distance`'s."""
    lo = jnp.minimum(jnp.minimum(depth[0], depth[1]), depth[2])
    hi = jnp.maximum(jnp.maximum(depth[0], depth[1]), depth[2])
    eps = float(np.finfo(t_plane.dtype).eps)
    slack = rounded(jnp.maximum(jnp.abs(lo), jnp.abs(hi)) * (_DEPTH_SLACK * eps), zero)
    ok = jnp.isfinite(t_plane) & (t_plane >= lo - slack) & (t_plane <= hi + slack)
    return jnp.where(ok, t_plane, t_sheared)


def plane_distance(ray: Ray, tri, rel):
    """t of the ray's crossing with each triangle's plane: dot(Ng, v0 - o) / dot(Ng, d), with
    Ng = (v1 - v0) x (v2 - v0) from the triangle's own edges (as Embree's robust mode does).
    ``tri``: three :data:`Vec`; ``rel``: the vertices minus the origin (:attr:`Sheared.rel`).

    Woop et al.'s T / det computes t from the sheared vertices relative to the origin: its error
    grows with the triangle's size over the hit distance (measured: up to ~1000 float32 ulps,
    20 at the 99th percentile, for rays from just inside box.STL's large faces). The edges here
    do not depend on the origin, so the error stays a few ulps; the watertight inside test is
    unchanged (t only decides *where*, never *whether*). A ray parallel to the plane in this
    arithmetic (dot(Ng, d) = 0, e.g. every ray against a triangle whose 3D edges are exactly
    parallel) gets t = +inf here; :func:`hit_distance` then takes Woop's sheared t instead, so
    that a hit of the inside test is never lost."""
    z = ray.zero
    v0, v1, v2 = tri
    e1 = tuple(v1[a] - v0[a] for a in range(3))
    e2 = tuple(v2[a] - v0[a] for a in range(3))
    ng = _cross(e1, e2, z)
    num = _dot(ng, rel[0], z)
    den = _dot(ng, ray.dir, z)
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, jnp.ones_like(den)), jnp.inf)


def triangles_moller_trumbore(ray: Ray, tri):
    """Moller-Trumbore (1997): fast, neither watertight (a ray through a shared edge can slip
    between its triangles) nor exactly once (or be counted by both).
    Returns (t, u, v) as :func:`triangles_watertight` does."""
    if isinstance(tri, list):
        return [triangles_moller_trumbore(ray, t) for t in tri]
    if not isinstance(tri, tuple):
        tri = vertices(tri)
    v0, v1, v2 = tri
    z = ray.zero
    e1 = tuple(v1[a] - v0[a] for a in range(3))
    e2 = tuple(v2[a] - v0[a] for a in range(3))
    p = _cross(ray.dir, e2, z)
    det = _dot(e1, p, z)
    rcp = 1.0 / jnp.where(det == 0, jnp.ones_like(det), det)
    s = tuple(ray.org[a] - v0[a] for a in range(3))
    u = _dot(s, p, z) * rcp
    q = _cross(s, e1, z)
    v = _dot(ray.dir, q, z) * rcp
    t = _dot(e2, q, z) * rcp
    rel = tuple(tuple(vv[a] - ray.org[a] for a in range(3)) for vv in tri)
    return _finish(ray, rel, t, (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1)), u, v


def clamp_to_entry(ray: Ray, rel, t):
    """Hit distances t raised to at least the entry distance of each triangle's bounding box,
    computed exactly as :func:`slab` computes it (a non-finite t is returned as it is). ``rel``:
    the three vertices minus the ray's origin (:attr:`Sheared.rel`).

    Why: the traversals cull a child whose entry distance exceeds ``cull_bound(best t)``. In exact
    arithmetic a hit inside a box is never before the box's entry, but the computed t of a
    triangle lying on a box face (or grazed near a far vertex) can be below the computed entry
    by far more than ``cull_bound``'s slack (measured on box.STL: up to 1e-3 relative, about
    3000 times the slack). After the clamp, for every box B that bounds the triangle, the computed
    entry of B is <= the clamped t: B's lower corner is <= the triangle's in every coordinate, so
    fl(lo_B - org) <= fl(min_i v_i - org) = min_i fl(v_i - org) (rounding is monotone), and the
    product with 1/d and the maximum over the axes keep the order (for +-inf reciprocals too,
    reading NaN as -inf as :func:`slab` does). Hence a child holding the best hit is never
    culled by it, on any re-descent. The clamp also moves t toward the exact distance (the exact
    hit is never before the exact entry), by at most the triangle test's own error."""
    a, b, c = rel
    near = []
    for k in range(3):
        lo = jnp.minimum(jnp.minimum(a[k], b[k]), c[k])
        hi = jnp.maximum(jnp.maximum(a[k], b[k]), c[k])
        near.append(jnp.where(jnp.signbit(ray.dir[k]), hi, lo))
    tn = [jnp.where(jnp.isnan(n * ray.inv[k]), -jnp.inf, n * ray.inv[k]) for k, n in enumerate(near)]
    entry = jnp.maximum(jnp.maximum(tn[0], tn[1]), tn[2])
    return jnp.where(jnp.isfinite(t), jnp.maximum(t, entry), t)


def _finish(ray: Ray, rel, t, hit):
    """What both triangle tests do last: t of the hits (``hit``) clamped to the triangles' box
    entries (:func:`clamp_to_entry`), the interval [tmin, tmax] applied to the clamped t (a NaN t
    never passes), -0.0 read as +0.0; +inf for everything else."""
    t = clamp_to_entry(ray, rel, t)
    ok = hit & (t >= ray.tmin) & (t <= ray.tmax)
    t = jnp.where(t == 0, jnp.zeros_like(t), t)
    return jnp.where(ok, t, jnp.inf)


def triangles(ray: Ray, tri, intersector: str):
    """The triangle test every traversal and the brute force use: (t, u, v) for the triangles
    ``tri`` (an array [K, 3, 3] or three :data:`Vec`), t = +inf where there is no hit in
    [tmin, tmax] (``intersector``: "watertight" or "moller-trumbore"; both end in
    :func:`_finish`)."""
    if intersector == WATERTIGHT:
        return triangles_watertight(ray, tri)
    if intersector == MOLLER_TRUMBORE:
        return triangles_moller_trumbore(ray, tri)
    raise ValueError(f"intersector={intersector!r} is not one of {INTERSECTORS}")


class Best(NamedTuple):
    """The closest hit so far. Ties in t go to the smaller primitive id, so the answer does
    not depend on the order in which leaves are visited."""

    t: jax.Array
    prim: jax.Array
    u: jax.Array
    v: jax.Array


INT_MAX = np.iinfo(np.int32).max


def no_hit(dtype, shape=()) -> Best:
    return Best(jnp.full(shape, jnp.inf, dtype), jnp.full(shape, INT_MAX, jnp.int32),
                jnp.zeros(shape, dtype), jnp.zeros(shape, dtype))


def closest_of(t, prim, u, v, valid) -> Best:
    """Lexicographic minimum of (t, prim) over candidates [K] (the last axis) where valid; its u
    and v are the picked candidate's own bits (a max over a single finite value: the same bits
    as :func:`merge` folding the candidates one by one gives, -0.0 included). No valid hit gives
    :func:`no_hit`."""
    t = jnp.where(valid, t, jnp.inf)
    tm = jnp.min(t, axis=-1)
    pm = jnp.min(jnp.where(valid & (t == tm[..., None]) & (tm[..., None] < jnp.inf), prim, INT_MAX), axis=-1)
    pick = valid & (prim == pm[..., None]) & (t == tm[..., None])
    found = jnp.any(pick, axis=-1)
    um = jnp.where(found, jnp.max(jnp.where(pick, u, -jnp.inf), axis=-1), 0).astype(u.dtype)
    vm = jnp.where(found, jnp.max(jnp.where(pick, v, -jnp.inf), axis=-1), 0).astype(v.dtype)
    return Best(tm, pm, um, vm)


def better(a: Best, b: Best):
    """a is strictly better than b."""
    return (a.t < b.t) | ((a.t == b.t) & (a.prim < b.prim))


def merge(best: Best, cand: Best) -> Best:
    take = better(cand, best)
    return Best(*(jnp.where(take, c, o) for c, o in zip(cand, best)))


def test_leaf(ray: Ray, bvh_tri, bvh_prim, first, count, max_leaf: int, t_limit, intersector: str):
    """Test the triangles first ... first+count-1 (count <= max_leaf) against the ray.
    Hits beyond t_limit are not accepted. Returns the leaf's best candidate and its number of
    hits in [tmin, t_limit]."""
    rows = first + jnp.arange(max_leaf, dtype=jnp.int32)
    in_leaf = jnp.arange(max_leaf) < count
    rows_c = jnp.where(in_leaf, rows, 0)
    tri = bvh_tri[rows_c]
    prim = bvh_prim[rows_c]
    t, u, v = triangles(ray, tri, intersector)
    valid = in_leaf & (t <= t_limit)
    return closest_of(t, prim, u, v, valid), jnp.sum(valid & (t < jnp.inf)).astype(jnp.int32)
