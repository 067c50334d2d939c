"""The properties of trail's derivatives (:mod:`trail.derivatives`), each with its preconditions.

Each is a plain function of a generated :class:`~properties.strategies.Case` (a tree, its
triangles, k and rays), raising ``AssertionError`` with the case when it fails, like
:mod:`properties.theorems`; ``trail check`` runs them with the theorems (:data:`THEOREMS`).
Hits come from trail's own kernels: the property harness's R(k) (k and N traced, one compile
for all of them), F and brute force (:mod:`properties.harness`), wrapped in the public
derivative rule (:func:`trail.derivatives.hit`); the finite-difference property uses the
public float64 brute force on the case's tree (the same triangle test and the same hits as
R(k) and F, by the closest-hit theorem) and :func:`trail.refit`.

- :func:`derivatives_match_finite_differences`: jvp against central differences in float64,
  with respect to origins, directions and vertices (through refit), within a derived bound
  (:func:`finite_difference_bound`).
- :func:`derivatives_bit_identical`: R(k), F and brute force give the same derivative bits,
  forward and reverse, and those bits are the formula evaluated with every operation rounded on
  its own (:func:`reference_jacobian`): what no FMA contraction in any program means.
- :func:`reverse_equals_forward`: ``jacrev`` = ``jacfwd``.
- :func:`derivatives_zero_without_hit`: zero tangents and cotangents on misses and invalid
  rays, and no NaN anywhere.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from trail import buckets, derivatives, visit
from trail.api import Hit
from trail.bvh import next_bucket, pad
from trail.restart import CULLS

from . import harness
from .strategies import Case

GROUPS = derivatives.INPUTS  # origin, direction, v0, v1, v2
FIELDS = derivatives.OUTPUTS  # t, u, v


# ---- trail's hits, differentiable ----------------------------------------------------------

def _padded(case: Case):
    from .theorems import _padded as padded

    return padded(case)


def _rays(case: Case):
    """The case's rays padded to the harness's ray bucket (jnp float32) and their count."""
    r = len(case.origins)
    rays = buckets.pad_rays(case.origins, case.directions, case.tmin, case.tmax,
                            next_bucket(r, minimum=16))
    return tuple(jnp.asarray(x) for x in rays), r


def tracer(width, k, *, algorithm: str, depth: int, query: str = "closest"):
    """``trace(bvh, o, d, tmin, tmax) -> trail.Hit`` over the harness's kernels (R(k) for
    "restart", F for "full", or "brute"; ``width`` and ``k`` int32 arrays, traced or not; the
    BVH padded by :func:`properties.harness.bucket`, ``depth`` its depth bucket; ``query``
    "closest", "any" or "all", the hit each reports), traceable: the traversal that
    :func:`trail.derivatives.hit` wraps."""
    cull = jnp.asarray(CULLS.index("none"), jnp.int32)
    query = jnp.asarray(visit.QUERIES.index(query), jnp.int32)

    def trace(bvh, o, d, tmin, tmax):
        tr = harness._run(bvh.lo, bvh.hi, bvh.kind, bvh.index, bvh.count, bvh.tri, bvh.prim,
                          o, d, tmin, tmax, width, k, cull, query, algorithm=algorithm,
                          intersector="watertight", record=harness.RECORD, depth=depth,
                          variant=harness._VARIANT[0])
        b = tr.query.best
        miss = b.t == jnp.inf
        zero = jnp.zeros((), b.t.dtype)
        return Hit(t=b.t, prim=jnp.where(miss, -1, b.prim).astype(jnp.int32),
                   u=jnp.where(miss, zero, b.u), v=jnp.where(miss, zero, b.v))

    return trace


def harness_trace(case: Case, algorithm: str, query: str = "closest"):
    """:func:`tracer` for ``case`` (its width, its k, its depth bucket)."""
    return tracer(jnp.asarray(case.width, jnp.int32), jnp.asarray(case.k, jnp.int32),
                  algorithm=algorithm, depth=harness._depth_bucket(case.bvh), query=query)


def _hit_fn(case: Case, algorithm: str, query: str = "closest"):
    """(o, d, tri) -> (t, u, v) of ``algorithm`` on the case's padded BVH, differentiable."""
    padded = _padded(case)
    (_, _, t0, t1), _ = _rays(case)
    trace = harness_trace(case, algorithm, query)

    def f(o, d, tri):
        h = derivatives.hit(trace, dataclasses.replace(padded, tri=tri), o, d, t0, t1)
        return h.t, h.u, h.v

    return f


def derivatives_of(case: Case, algorithm: str, do, dd, dtri, ct, query: str = "closest"):
    """Forward tangents (t, u, v) [R] for tangents ``do``, ``dd`` [R, 3], ``dtri`` [P, 3, 3], and
    reverse cotangents (o, d, tri) for cotangents ``ct`` (three [R]), eagerly (the rule's own
    compiled programs), plus the hit's (t, prim, u, v): all numpy."""
    (o, d, t0, t1), r = _rays(case)
    padded = _padded(case)
    f = _hit_fn(case, algorithm, query)
    (t, u, v), tan = jax.jvp(f, (o, d, padded.tri), (do, dd, dtri))
    _, pull = jax.vjp(f, o, d, padded.tri)
    cot = pull(ct)
    prim = np.asarray(harness_trace(case, algorithm, query)(padded, o, d, t0, t1).prim)
    return (tuple(np.asarray(x) for x in tan), tuple(np.asarray(x) for x in cot),
            (np.asarray(t), prim, np.asarray(u), np.asarray(v)))


@functools.partial(jax.jit, static_argnames=("algorithm", "depth"))
def _in_program(lo, hi, kind, index, count, tri, prim, o, d, t0, t1, width, k, do, dd, dtri, ct,
                *, algorithm, depth):
    """The same derivatives as :func:`derivatives_of`, inside one compiled program with the
    traversal (as in a user's jitted training step)."""
    from trail.bvh import BVH

    bvh = BVH(lo, hi, kind, index, count, tri, prim, width=16, depth=depth, max_leaf=16)
    trace = tracer(width, k, algorithm=algorithm, depth=depth)

    def f(o, d, tri):
        h = derivatives.hit(trace, dataclasses.replace(bvh, tri=tri), o, d, t0, t1)
        return h.t, h.u, h.v

    _, tan = jax.jvp(f, (o, d, tri), (do, dd, dtri))
    _, pull = jax.vjp(f, o, d, tri)
    return tan, pull(ct)


def derivatives_in_program(case: Case, algorithm: str, do, dd, dtri, ct):
    """:func:`_in_program` for the case (numpy tangents and cotangents)."""
    (o, d, t0, t1), _ = _rays(case)
    p = _padded(case)
    tan, cot = _in_program(p.lo, p.hi, p.kind, p.index, p.count, p.tri, p.prim, o, d, t0, t1,
                           jnp.asarray(case.width, jnp.int32), jnp.asarray(case.k, jnp.int32),
                           do, dd, dtri, ct, algorithm=algorithm,
                           depth=harness._depth_bucket(case.bvh))
    return tuple(np.asarray(x) for x in tan), tuple(np.asarray(x) for x in cot)


# ---- the reference: the formula with every operation rounded on its own ----------------------

def _flush(x):
    """x with subnormal values flushed to zero (sign kept), as XLA's CPU backend computes."""
    tiny = np.finfo(x.dtype).tiny
    return np.where(np.abs(x) < tiny, np.copysign(np.zeros((), x.dtype), x), x)


def _cross(a, b):
    f = _flush
    return np.stack([f(f(a[..., 1] * b[..., 2]) - f(a[..., 2] * b[..., 1])),
                     f(f(a[..., 2] * b[..., 0]) - f(a[..., 0] * b[..., 2])),
                     f(f(a[..., 0] * b[..., 1]) - f(a[..., 1] * b[..., 0]))], axis=-1)


def reference_jacobian(o, d, tri, t, u, v):
    """The Jacobian of each hit, [R, 3 outputs, 5 inputs, 3 axes], and where it is defined,
    [R]: the module docstring's formula evaluated in numpy in the working precision with every
    operation rounded on its own (no fused multiply-add) and subnormals flushed, in the order
    :func:`trail.derivatives.jacobian_one` states. The bits a program without FMA contraction
    computes."""
    f = _flush
    with np.errstate(all="ignore"):
        o, d, tri, t, u, v = (f(np.asarray(x)) for x in (o, d, tri, t, u, v))
        e1 = f(tri[:, 1] - tri[:, 0])
        e2 = f(tri[:, 2] - tri[:, 0])
        n = _cross(e1, e2)
        p = f(n * d)
        den = f(f(p[:, 0] + p[:, 1]) + p[:, 2])
        inv = f(np.ones((), den.dtype) / np.where(den != 0, den, 1))
        g = f(np.stack([-n, _cross(e2, d), _cross(d, e1)], axis=1) * inv[:, None, None])
        one = np.ones_like(t)
        w = np.stack([one, t, -f(f(one - u) - v), -u, -v], axis=1)
        jac = f(g[:, :, None, :] * w[:, None, :, None])
    ok = (den != 0) & np.all(np.isfinite(jac), axis=(1, 2, 3))
    return np.where(ok[:, None, None, None], jac, 0), ok


def reference_tangent(jac, ok, xs):
    """(dt, du, dv) for input tangents ``xs`` [5 groups][R, 3]: each product rounded, summed
    group by group, axis by axis (the order of :func:`trail.derivatives.tangent`)."""
    out = []
    for q in range(3):
        acc = np.zeros(jac.shape[0], jac.dtype)
        first = True
        for i, x in enumerate(xs):
            for k in range(3):
                p = _flush(jac[:, q, i, k] * x[:, k])
                acc = p if first else _flush(acc + p)
                first = False
        out.append(np.where(ok, acc, 0))
    return out


def reference_cotangent(jac, ok, ct):
    """The cotangent of each input group [5][R, 3] for output cotangents ``ct`` (t, u, v) [R]:
    each product rounded, summed v + u first, then + t (the order in which JAX's reverse pass
    accumulates the three outputs' contributions)."""
    p = [_flush(jac[:, q] * ct[q][:, None, None]) for q in range(3)]
    s = _flush(_flush(p[2] + p[1]) + p[0])
    return [np.where(ok[:, None], s[:, i], 0) for i in range(5)]


# ---- the finite-difference bound ---------------------------------------------------------------

def _norm(x):
    return np.linalg.norm(x, axis=-1)


def hit_error_bound(o, d, tri, t, u, v, unit: float):
    """Upper bounds on the rounding error of trail's watertight (t, u, v) for one float format
    (``unit`` = its unit roundoff), per ray, from the exact geometry (float64 arrays, [R, ...]).
    First order in ``unit``; the derivation:

    - t, plane form (:func:`trail.intersect.plane_distance`): the edges and v0 - o are rounded
      once each; n = e1 x e2 has ||dn|| <= 5 u E (E = ||e1|| ||e2||: the cross product's two
      roundings per component give sqrt(2) gamma_2 E, the edges' 2 u E); a dot product adds
      gamma_3 ||a|| ||b||. So |d num| <= u (4 ||n|| + 5 E) R and |d den| <= u (3 ||n|| + 5 E)
      ||d|| (R = max_i ||v_i - o|| >= ||v0 - o||), and |dt| <= (|d num| + |t| |d den|) / D + u |t|
      with D = |n . d|.
    - t, sheared form (:func:`trail.intersect.sheared_distance`, taken where the plane form is
      out of range): the sheared coordinates have |dx| <= 7 u R (two roundings of a_kx,
      gamma_3 on s_x a_kz, |a_kx| + |a_kz| <= sqrt(2) R); an edge function |dU| <= 48 u R^2; the
      determinant |d det| <= 168 u R^2; each weight w = U / det is off by <= u (216 R^2 / |det|
      + 2); with the depths z_i (gamma_3 each) and the combination's 5 roundings,
      |dt| <= u Z (648 R^2 / |det| + 14), Z = max_i |z_i|, |det| = D / ||d||_inf.
    - the clamp to the triangle's box entry (:func:`trail.intersect.clamp_to_entry`) moves t
      towards the exact value, or to an entry at most 3 u |t| past it: + 3 u |t|.
    - u = V / det: |du| <= u ((48 + 168 |u|) R^2 / |det| + 2 |u|); v likewise.

    Returns (dt, du, dv) bounds [R] each; the plane and sheared bounds' maximum for t (the test
    takes one of them)."""
    v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    n = np.cross(e1, e2)
    nn, E = _norm(n), _norm(e1) * _norm(e2)
    D = np.abs(np.sum(n * d, axis=-1))
    nd = _norm(d)
    rel = tri - o[:, None, :]
    R = _norm(rel).max(axis=1)
    kz = np.argmax(np.abs(d), axis=-1)
    dz = d[np.arange(len(d)), kz]
    det = D / np.abs(dz)
    Z = np.abs(rel[np.arange(len(d)), :, kz] / dz[:, None]).max(axis=1)
    at = np.abs(t)
    with np.errstate(divide="ignore", invalid="ignore"):
        plane = ((4 * nn + 5 * E) * R + at * (3 * nn + 5 * E) * nd) / D + at
        sheared = Z * (648 * R ** 2 / det + 14)
        dt = unit * (np.maximum(plane, sheared) + 3 * at)
        du = unit * ((48 + 168 * np.abs(u)) * R ** 2 / det + 2 * np.abs(u))
        dv = unit * ((48 + 168 * np.abs(v)) * R ** 2 / det + 2 * np.abs(v))
    return dt, du, dv


def jacobian_error_bound(o, d, tri, t, u, v, unit: float, group: int, axis: int):
    """Upper bound [R, 3] on the rounding error of trail's Jacobian entries
    J[:, q, group, axis] (q = t, u, v), first order in ``unit``: J = g_q w_group, with
    g_t = -n / D, g_u = (e2 x d) / D, g_v = (d x e1) / D (D = n . d) and w = 1, t, -(1 - u - v),
    -u, -v. |dD| <= u (3 ||n|| + 5 E) ||d||, ||dn|| <= 5 u E, ||d(e x d)|| <= 4 u ||e|| ||d||
    (as in :func:`hit_error_bound`); 1 / D and the product with it round twice; w carries the
    hit's own error (:func:`hit_error_bound`; 1 - u - v two roundings more); J = g w once."""
    v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    n = np.cross(e1, e2)
    nn, E = _norm(n), _norm(e1) * _norm(e2)
    Ds = np.sum(n * d, axis=-1)
    D = np.abs(Ds)
    nd = _norm(d)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel_den = unit * (3 * nn + 5 * E) * nd / D + 2 * unit
        g = np.stack([-n, np.cross(e2, d), np.cross(d, e1)], axis=1) / Ds[:, None, None]  # [R, 3, 3]
        num_err = np.stack([5 * unit * E, 4 * unit * _norm(e2) * nd, 4 * unit * _norm(e1) * nd], axis=1) / D[:, None]
        dg = num_err + np.abs(g[:, :, axis]) * rel_den[:, None]
    dt, du, dv = hit_error_bound(o, d, tri, t, u, v, unit)
    one = np.ones_like(t)
    w = [one, t, -(1 - u - v), -u, -v][group]
    dw = [0 * one, dt, du + dv + 2 * unit, du, dv][group]
    gq = np.abs(g[:, :, axis])
    return dg * np.abs(w)[:, None] + gq * dw[:, None] + unit * gq * np.abs(w)[:, None]


def truncation_bound(o, d, tri, group: int, axis: int, h):
    """The exact truncation error of the central difference, bounded: [R, 3] (t, u, v).

    The hit x = (t, u, v) solves M x = b, M = [d | -e1 | -e2], b = v0 - o, and moving one
    coordinate (``group``, ``axis``) by s makes M and b affine in s: M0 + s M1, b0 + s b1. With
    A = M0^-1 M1 and x1 = x'(0) = M0^-1 (b1 - M1 x0), x(s) = x0 + sum_{j>=1} s^j (-A)^(j-1) x1,
    so the central difference is x1 + sum_{j>=1} (hA)^(2j) x1, and its error has infinity norm at
    most a^2 / (1 - a^2) ||x1|| with a = h ||A|| (h ||A|| < 1; infinite otherwise). An origin
    moves b only (A = 0: no truncation error at all)."""
    v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    m0 = np.stack([d, -e1, -e2], axis=-1)  # columns
    r = len(d)
    ek = np.zeros((r, 3))
    ek[:, axis] = 1.0
    m1 = np.zeros((r, 3, 3))
    b1 = np.zeros((r, 3))
    if group == 0:
        b1 = -ek
    elif group == 1:
        m1[:, :, 0] = ek
    elif group == 2:
        m1[:, :, 1] = ek
        m1[:, :, 2] = ek
        b1 = ek
    elif group == 3:
        m1[:, :, 1] = -ek
    else:
        m1[:, :, 2] = -ek
    with np.errstate(all="ignore"):
        regular = np.all(np.isfinite(m0), axis=(1, 2))
        m0 = np.where(regular[:, None, None], m0, np.eye(3))
        regular &= np.linalg.det(m0) != 0
        m0 = np.where(regular[:, None, None], m0, np.eye(3))  # a singular system: no bound (inf)
        x0 = np.linalg.solve(m0, np.where(regular[:, None], v0 - o, 0)[..., None])[..., 0]
        a_mat = np.linalg.solve(m0, m1)
        x1 = np.linalg.solve(m0, (b1 - np.einsum("rij,rj->ri", m1, x0))[..., None])[..., 0]
        a = h * np.abs(a_mat).sum(axis=-1).max(axis=-1)
        err = np.where(regular & (a < 1), a ** 2 / (1 - a ** 2), np.inf) * np.abs(x1).max(axis=-1)
    return np.broadcast_to(err[:, None], (r, 3))


def finite_difference_bound(o, d, tri, hits, plus, minus, h, jvp, fd, group, axis):
    """The bound on |central difference - jvp| [R, 3] (t, u, v) that
    :func:`derivatives_match_finite_differences` checks, float64: the truncation error
    (:func:`truncation_bound`), the rounding of the primal at both ends divided by 2h
    (:func:`hit_error_bound` on the perturbed geometry), the subtraction and division of the
    difference (2 u |fd|) and the error of trail's own Jacobian entry
    (:func:`jacobian_error_bound`; a one-hot tangent reads that entry exactly), times 1.01 for
    the terms of second order in u (the precondition keeps u times the conditioning below
    1e-6, so they are below 1e-6 of the bound)."""
    unit = float(np.finfo(np.float64).eps) / 2
    trunc = truncation_bound(o, d, tri, group, axis, h)
    ends = [np.stack(hit_error_bound(*geo, *hx, unit), axis=-1)
            for geo, hx in ((plus, hits[1]), (minus, hits[2]))]
    rounding = (ends[0] + ends[1]) / (2 * h[:, None]) + 2 * unit * np.abs(fd)
    jac = jacobian_error_bound(o, d, tri, *hits[0], unit, group, axis)
    return 1.01 * (trunc + rounding + jac)


# ---- the properties ----------------------------------------------------------------------------

MARGIN = 1e-3  # smallest barycentric of a hit judged against finite differences
MIN_COS = 1e-3  # smallest |cos| between the ray and the triangle's normal judged
STEP = 2.0 ** -20  # the difference step, relative to the triangle's size
MAX_CONDITION = 1e-6  # largest unit roundoff times the conditioning R^2 ||d|| / |n . d| judged


def _float64_case(case: Case):
    """(bvh, soup, rays): the case's BVH in float64 in one shape per size class (the public
    bucket, depth 16 for the trees of the suite), its triangles by primitive id [P, 3, 3] (padded
    to the BVH's triangle rows: refit reads rows by id) and its rays padded to the harness's
    ray bucket (padding rays are empty intervals: they hit nothing)."""
    padded = _padded(case)
    b = pad(padded, depth=max(16, padded.depth))
    put = jax.device_put
    b = dataclasses.replace(b, lo=put(np.asarray(b.lo, np.float64)), hi=put(np.asarray(b.hi, np.float64)),
                            tri=put(np.asarray(b.tri, np.float64)))
    soup = np.zeros((b.num_triangles, 3, 3))
    soup[:len(case.triangles)] = case.triangles
    r = len(case.origins)
    rays = buckets.pad_rays(*(x.astype(np.float64) for x in (case.origins, case.directions, case.tmin, case.tmax)),
                            next_bucket(r, minimum=16))
    return buckets.bucket(b), soup, rays


def _hits64(bvh, t0, t1):
    """(o, d, soup) -> (t, prim, u, v) of the public float64 brute force on ``bvh`` refit to the
    triangle soup (differentiable in all three)."""
    import trail

    def f(o, d, soup):
        h = trail.closest_hit_brute_force(trail.refit(bvh, soup), o, d, tmin=t0, tmax=t1)
        return h.t, h.prim, h.u, h.v

    return f


def derivatives_match_finite_differences(case: Case, *, margin: float = MARGIN,
                                         min_cos: float = MIN_COS, step: float = STEP):
    """jvp of (t, u, v) agrees with the central difference in float64, for every coordinate of
    the origin, the direction and the hit triangle's three vertices (moved through
    :func:`trail.refit`), within :func:`finite_difference_bound`.

    Preconditions, per ray and coordinate (counted in the returned ``judged``/``skipped``): the
    ray hits; the hit's barycentrics are all at least ``margin``; |cos| between the ray and the
    triangle's normal is at least ``min_cos``; unit roundoff times R^2 ||d|| / |n . d| is at most
    MAX_CONDITION (the bound's first-order terms dominate); both perturbed inputs are exact
    (x +- h represented exactly, so the step is h); the ray hits the same triangle at both
    ends (visibility unchanged: a silhouette is not differentiated); and the truncation bound is
    finite (h ||A|| < 1). The step is h = ``step`` times the hit triangle's longest edge (an
    origin or a vertex; for a direction, over |t|, at most ``step`` ||d||), rounded to a power of
    two. Returns the counts and ``worst``, the largest |difference| / bound judged."""
    with jax.enable_x64(True):
        return _finite_differences(case, margin, min_cos, step)


def _finite_differences(case, margin, min_cos, step):
    bvh, soup, (o, d, t0, t1) = _float64_case(case)
    r = len(case.origins)
    f = _hits64(bvh, t0, t1)
    t, prim, u, v = (np.asarray(x) for x in f(o, d, soup))
    hit = prim >= 0
    hit[r:] = False
    tri = soup[np.where(hit, prim, 0)]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    n = np.cross(e1, e2)
    with np.errstate(all="ignore"):
        cos = np.abs(np.sum(n * d, axis=-1)) / (_norm(n) * _norm(d))
        cond = _norm(tri - o[:, None, :]).max(axis=1) ** 2 * _norm(d) / np.abs(np.sum(n * d, axis=-1))
    inside = np.minimum(np.minimum(u, v), 1 - u - v) >= margin
    eligible = hit & inside & (cos >= min_cos) & (np.finfo(np.float64).eps / 2 * cond <= MAX_CONDITION)
    if not eligible.any():
        return {"judged": 0, "skipped": 0, "worst": 0.0}
    edges = lambda x: np.maximum(np.maximum(_norm(x[:, 1] - x[:, 0]), _norm(x[:, 2] - x[:, 0])),  # noqa: E731
                                 _norm(x[:, 2] - x[:, 1]))
    pow2 = lambda x: np.exp2(np.round(np.log2(np.maximum(x, 1e-300))))  # noqa: E731
    with np.errstate(all="ignore"):
        longest = edges(tri)
        h_tri = pow2(step * np.where(edges(soup) > 0, edges(soup), 1.0))  # per triangle
        steps = [pow2(step * longest), pow2(step * np.minimum(longest / np.abs(t), _norm(d)))]
    # every coordinate moved by +-h at once, for all rays (rays are independent; a vertex moves
    # in every triangle, and a ray depends on its own triangle only): 15 coordinates x 2 signs,
    # traced in one batched call, and 15 one-hot tangents in one batched jvp
    coords = [(g, k) for g in range(5) for k in range(3)]
    inputs = {sign: [] for sign in (1.0, -1.0)}
    tangents = []
    for g, k in coords:
        dx = [np.zeros_like(o), np.zeros_like(d), np.zeros_like(soup)]
        if g < 2:
            dx[g][:, k] = 1.0
            hs = steps[g]
        else:
            dx[2][:, g - 2, k] = 1.0
            hs = h_tri
        tangents.append(dx)
        for sign in (1.0, -1.0):
            moved = [o.copy(), d.copy(), soup.copy()]
            if g < 2:
                moved[g][:, k] += sign * hs
            else:
                moved[2][:, g - 2, k] += sign * hs
            inputs[sign].append(moved)
    stack = lambda xs: [np.stack([x[i] for x in xs]) for i in range(3)]  # noqa: E731
    ends = {sign: [np.asarray(x) for x in jax.vmap(f)(*stack(inputs[sign]))] for sign in inputs}
    jvps = jax.vmap(lambda a, b, c: jax.jvp(f, (o, d, soup), (a, b, c))[1])(*stack(tangents))
    jvps = np.stack([np.asarray(jvps[i]) for i in (0, 2, 3)], axis=-1)  # [15, R, 3] (t, u, v)
    judged = skipped = 0
    worst = 0.0
    for c, (g, k) in enumerate(coords):
        h = steps[g] if g < 2 else h_tri[np.where(hit, prim, 0)]
        x = (o, d)[g][:, k] if g < 2 else tri[:, g - 2, k]
        with np.errstate(all="ignore"):
            exact = ((x + h) - x == h) & (x - (x - h) == h)
        tp, pp, up, vp = (x[c] for x in ends[1.0])
        tm, pm, um, vm = (x[c] for x in ends[-1.0])
        same = (pp == prim) & (pm == prim)
        ok = eligible & exact & same
        with np.errstate(all="ignore"):
            fd = np.stack([(a - b) / (2 * h) for a, b in ((tp, tm), (up, um), (vp, vm))], axis=-1)
            geo = [(inp[0], inp[1], inp[2][np.where(hit, prim, 0)]) for inp in (inputs[1.0][c], inputs[-1.0][c])]
            bound = finite_difference_bound(o, d, tri, ((t, u, v), (tp, up, vp), (tm, um, vm)), geo[0], geo[1],
                                            h, jvps[c], fd, g, k)
            finite = np.all(np.isfinite(bound), axis=-1)  # h ||A|| < 1 (see truncation_bound)
            err = np.abs(fd - jvps[c])
        skipped += int(np.sum(eligible & ~(ok & finite)))
        ok &= finite
        judged += int(ok.sum())
        with np.errstate(all="ignore"):
            worst = max(worst, float(np.where(ok[:, None] & (bound > 0), err / bound, 0.0).max()))
        bad = ok[:, None] & ~(err <= bound)
        if bad.any():
            i, q = np.argwhere(bad)[0]
            raise AssertionError(
                f"d{FIELDS[q]}/d{GROUPS[g]}[{k}] of ray {i} (prim {prim[i]}): jvp {jvps[c][i, q]!r}, "
                f"central difference {fd[i, q]!r} (h={h[i]!r}), |difference| {err[i, q]:.3e} > "
                f"bound {bound[i, q]:.3e}\n{case.describe()}")
    return {"judged": judged, "skipped": skipped, "worst": worst}


ALGORITHMS = ("restart", "full", "brute")


def _random_tangents(case: Case, seed: int):
    (o, _, _, _), r = _rays(case)
    p = _padded(case).tri.shape[0]
    rng = np.random.default_rng(seed)
    f32 = np.float32
    do = rng.normal(size=o.shape).astype(f32)
    dd = rng.normal(size=o.shape).astype(f32)
    dtri = rng.normal(size=(p, 3, 3)).astype(f32)
    ct = tuple(rng.normal(size=o.shape[0]).astype(f32) for _ in range(3))
    return do, dd, dtri, ct


def _bits(x):
    x = np.asarray(x)
    return x.view(np.uint32 if x.dtype == np.float32 else np.uint64)


def _first_difference(a, b, *, signed_zeros: bool = True):
    """The first element whose bits differ (None: none); ``signed_zeros=False`` counts +0 and
    -0 as the same (a scatter-add into zeros turns -0 into +0)."""
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    diff = _bits(a) != _bits(b)
    if not signed_zeros:
        diff &= ~((a == 0) & (b == 0))
    diff = np.flatnonzero(diff)
    return None if diff.size == 0 else int(diff[0])


def _check_reference(case: Case, hit, tan, cot, tangents, name: str):
    """``tan``/``cot`` (the derivatives of ``hit``, the reported (t, prim, u, v)) are the formula
    rounded op by op at that hit; returns which rays have a derivative."""
    do, dd, dtri, ct = tangents
    ref_tan, ref_cot = tan, cot
    r = len(case.origins)
    t, prim, u, v = hit
    (o, d, _, _), _ = _rays(case)
    o, d = np.asarray(o), np.asarray(d)
    padded = _padded(case)
    tri_rows = np.asarray(padded.tri)
    row_of = {int(p): i for i, p in enumerate(np.asarray(padded.prim)) if p >= 0}
    rows = np.array([row_of.get(int(p), 0) for p in prim])
    hitting = prim >= 0
    jac, ok = reference_jacobian(o, d, tri_rows[rows], np.where(hitting, t, 0), u, v)
    ok &= hitting
    jac = np.where(ok[:, None, None, None], jac, 0)
    g = dtri[rows]
    xs = [np.where(ok[:, None], x, 0) for x in (do, dd, g[:, 0], g[:, 1], g[:, 2])]
    want_tan = reference_tangent(jac, ok, xs)
    cts = [np.where(ok, c, 0) for c in ct]
    want_cot = reference_cotangent(jac, ok, cts)
    for q in range(3):
        i = _first_difference(ref_tan[q][:r], want_tan[q][:r])
        assert i is None, (f"{name}: d{FIELDS[q]} of ray {i}: trail {ref_tan[q][i]!r}, the formula rounded "
                           f"op by op {want_tan[q][i]!r}\n{case.describe()}")
    for gi, label in ((0, "origins"), (1, "directions")):
        i = _first_difference(ref_cot[gi][:r], want_cot[gi][:r])
        assert i is None, (f"{name}: cotangent of {label}, ray {i // 3}: trail {ref_cot[gi][:r].ravel()[i]!r}, "
                           f"the formula rounded op by op {want_cot[gi][:r].ravel()[i]!r}\n{case.describe()}")
    live = ok.copy()
    live[r:] = False  # padding rays
    hit_rows, times = np.unique(rows[live], return_counts=True)
    for rw in hit_rows[times == 1]:
        ray = int(np.flatnonzero(live & (rows == rw))[0])
        want = np.stack([want_cot[2 + j][ray] for j in range(3)])
        i = _first_difference(ref_cot[2][rw], want, signed_zeros=False)
        assert i is None, (f"{name}: cotangent of triangle row {rw} (ray {ray}): trail {ref_cot[2][rw].ravel()[i]!r}, "
                           f"the formula rounded op by op {want.ravel()[i]!r}\n{case.describe()}")
    return ok


def derivatives_bit_identical(case: Case, *, in_program: bool = True):
    """R(k), F and brute force give the same derivative bits: forward tangents of (t, u, v) and
    reverse cotangents of origins, directions and triangle rows, for random tangents and
    cotangents; eagerly (the rule's own compiled programs) and, with ``in_program``, inside one
    compiled program per traversal (as in a user's jitted training step). And every one equals
    the formula with each operation rounded on its own (:func:`reference_jacobian`,
    :func:`reference_tangent`, :func:`reference_cotangent`): no program contracts a product
    into an FMA. So are the derivatives of R(k)'s any-hit and all-hits queries, at the hit each
    reports. (Triangle-row cotangents are compared with the reference on rows that one ray
    hits; rows hit by several rays sum in the scatter's order, compared across traversals.)

    Preconditions: none (misses and invalid rays are compared too, as zeros)."""
    do, dd, dtri, ct = _random_tangents(case, seed=case.k * 7919 + len(case.origins))
    got, hits = {}, {}
    for alg in ALGORITHMS:
        tan, cot, hits[alg] = derivatives_of(case, alg, do, dd, dtri, ct)
        got[alg] = (tan, cot)
        if in_program:
            got[f"{alg} in one program"] = derivatives_in_program(case, alg, do, dd, dtri, ct)
    ref_name = "restart"
    ref_tan, ref_cot = got[ref_name]
    for name, (tan, cot) in got.items():
        for label, a, b in ([(f"d{q}", x, y) for q, x, y in zip(FIELDS, tan, ref_tan)]
                            + [(f"cotangent of {g}", x, y) for g, x, y in zip(("origins", "directions", "triangle rows"), cot, ref_cot)]):
            i = _first_difference(a, b)
            assert i is None, (f"{label}: {name} and R({case.k}) differ at element {i}: "
                               f"{np.asarray(a).ravel()[i]!r} vs {np.asarray(b).ravel()[i]!r}\n{case.describe()}")
    ok = _check_reference(case, hits[ref_name], ref_tan, ref_cot, (do, dd, dtri, ct), "closest")
    for query in ("any", "all"):  # the derivative of the hit each query reports (R(k), k traced)
        tan, cot, h = derivatives_of(case, "restart", do, dd, dtri, ct, query)
        _check_reference(case, h, tan, cot, (do, dd, dtri, ct), f"{query}-hit R({case.k})")
    return {"rays with a derivative": int(ok[:len(case.origins)].sum())}


class _Rows(NamedTuple):
    """What the derivative rule reads of a BVH: its triangle rows and their primitive ids."""

    tri: jax.Array
    prim: jax.Array


@jax.jit
def _jacobians(tri, prim_of_row, o, d, tmin, tmax, t, prim, u, v):
    """jacfwd and jacrev of (t, u, v) with respect to (o, d, tri) for the given hits: the rule
    alone, compiled once per shape (the traversal's hits are inputs, the rows traced)."""
    hit = Hit(t=t, prim=prim, u=u, v=v)

    def f(o, d, tri):
        h = derivatives.hit(lambda *_: hit, _Rows(tri, prim_of_row), o, d, tmin, tmax)
        return h.t, h.u, h.v

    return jax.jacfwd(f, argnums=(0, 1, 2))(o, d, tri), jax.jacrev(f, argnums=(0, 1, 2))(o, d, tri)


def reverse_equals_forward(case: Case):
    """``jax.jacrev`` and ``jax.jacfwd`` of (t, u, v) with respect to origins, directions and
    triangle rows give the same Jacobians (as values: +0 and -0 are equal), none of them NaN,
    for R(k)'s hits. With a one-hot tangent or cotangent the rule's sums add exact zeros to one
    product, so the two modes agree exactly, not just to rounding. (The rule alone is compiled,
    under the caller's jit with the BVH traced: the hits are R(k)'s, computed first.)
    Preconditions: none."""
    (o, d, t0, t1), r = _rays(case)
    padded = _padded(case)
    hit = harness_trace(case, "restart")(padded, o, d, t0, t1)
    fwd, rev = _jacobians(padded.tri, padded.prim, o, d, t0, t1, hit.t, hit.prim, hit.u, hit.v)
    for q, (a_row, b_row) in enumerate(zip(fwd, rev)):
        for g, a, b in zip(("origins", "directions", "triangle rows"), a_row, b_row):
            a, b = np.asarray(a), np.asarray(b)
            assert not np.isnan(a).any() and not np.isnan(b).any(), (
                f"NaN in the Jacobian of {FIELDS[q]} with respect to {g}\n{case.describe()}")
            bad = np.argwhere(a != b)
            assert bad.size == 0, (f"jacfwd {a[tuple(bad[0])]!r} != jacrev {b[tuple(bad[0])]!r}: "
                                   f"d{FIELDS[q]}/d{g} at {bad[0].tolist()}\n{case.describe()}")
    return {"nonzero entries": int(sum(np.count_nonzero(np.asarray(x)) for x in jax.tree_util.tree_leaves(fwd)))}


def derivatives_zero_without_hit(case: Case):
    """A ray that hits nothing (a miss, or an invalid ray: NaN/inf components, zero direction,
    an empty interval) has exactly zero tangents of t, u and v, and its origin and direction
    get exactly zero cotangents; a triangle row no ray hits gets a zero cotangent; and no
    tangent or cotangent of any ray is NaN, for random tangents and cotangents.
    Preconditions: none."""
    do, dd, dtri, ct = _random_tangents(case, seed=len(case.origins))
    tan, cot, (t, prim, u, v) = derivatives_of(case, "restart", do, dd, dtri, ct)
    r = len(case.origins)
    for name, x in [(f"d{q}", a) for q, a in zip(FIELDS, tan)] + [
            (f"cotangent of {g}", a) for g, a in zip(("origins", "directions", "triangle rows"), cot)]:
        assert not np.isnan(x).any(), f"{name} has NaN at {np.argwhere(np.isnan(x))[0].tolist()}\n{case.describe()}"
    none = prim[:r] < 0
    for q, a in zip(FIELDS, tan):
        bad = none & (a[:r] != 0)
        assert not bad.any(), (f"ray {np.flatnonzero(bad)[0]} ({case.ray_kinds[np.flatnonzero(bad)[0]]}) "
                               f"hits nothing but d{q} = {a[np.flatnonzero(bad)[0]]!r}\n{case.describe()}")
    for g, a in zip(("origins", "directions"), cot[:2]):
        bad = none & np.any(a[:r] != 0, axis=-1)
        assert not bad.any(), (f"ray {np.flatnonzero(bad)[0]} hits nothing but the cotangent of its "
                               f"{g} is {a[np.flatnonzero(bad)[0]].tolist()}\n{case.describe()}")
    padded = _padded(case)
    hit_rows = np.isin(np.asarray(padded.prim), prim[:r][prim[:r] >= 0])
    bad = ~hit_rows & np.any(cot[2] != 0, axis=(1, 2))
    assert not bad.any(), (f"triangle row {np.flatnonzero(bad)[0]} is hit by no ray but has cotangent "
                           f"{cot[2][np.flatnonzero(bad)[0]].tolist()}\n{case.describe()}")
    return {"rays without a hit": int(none.sum())}


THEOREMS = {
    "derivatives_match_finite_differences": derivatives_match_finite_differences,
    "derivatives_bit_identical": derivatives_bit_identical,
    "reverse_equals_forward": reverse_equals_forward,
    "derivatives_zero_without_hit": derivatives_zero_without_hit,
}
