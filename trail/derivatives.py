"""Derivatives of ray hits: the rule that makes the public traversals differentiable.

A traversal finds which triangle a ray hits; that search is a discrete choice with no
derivative, and it is never differentiated. What has a derivative is *where* the ray meets the
found triangle. With the triangle's vertices v0, v1, v2, edges e1 = v1 - v0, e2 = v2 - v0 and
normal n = e1 x e2, the hit (t, u, v) solves

    o + t d = v0 + u e1 + v e2                  (Embree's barycentrics, as trail reports them)

Differentiating, with r = do + t dd - ((1 - u - v) dv0 + u dv1 + v dv2):

    dt = -(n . r) / (n . d),   du = (e2 x d) . r / (n . d),   dv = (d x e1) . r / (n . d)

(dot the differentiated equation with n, with e2 x d and with d x e1; each kills two of the
three unknowns). This is the derivative of the hit on the found triangle's plane with
visibility held fixed: the found triangle is treated as constant, so a silhouette or an
occlusion boundary, where the found triangle changes, is a discontinuity that is not
differentiated (as in Mitsuba 3's detached traversal). The box of a BVH node carries no
derivative; only the triangle rows (``bvh.tri``) do, so gradients reach mesh vertices through
:func:`trail.refit`. ``tmin``/``tmax`` get no derivative (t does not depend on them away from
the interval's ends). A ray exactly parallel to the found triangle's plane (n . d = 0) cannot
hit it; a near-grazing one has large, finite derivatives (they grow as 1 / |n . d|).

What gets a zero tangent: misses and invalid rays (t = inf), ``prim``, ``stats``, ``record``,
``n_hits`` (``float0``: they are integers), and a hit on a triangle of zero area (n = 0, where
the hit point has no derivative), one where n . d rounds to zero, or one whose derivative
overflows the float range. Never NaN: the
formula is evaluated on a safe stand-in triangle for every ray that has no derivative, and the
result is selected away (the "where trick"), so no NaN or inf exists even in a branch that is
not taken, which reverse mode would otherwise multiply by zero into NaN.

Bit for bit across programs. The rule reads only the hit (t, prim, u, v), the ray and the
triangle's row, which every traversal (R(k), F, the brute force) returns bit for bit, and it
computes the same bits in every compiled program: the Jacobian's coefficients are computed in
the primal with :func:`trail.intersect.rounded` on every product (no FMA contraction), and the
tangent map, linear in the tangents, puts a rounding barrier on both sides
of each product of a coefficient with a tangent (:func:`rounded_linear`, the same bitcast barrier
as a primitive JAX knows to be linear). It transposes to itself, so in the reverse pass (the
products of coefficients with cotangents, then their sums) no product is fused into a
following add either.

Higher orders (``jax.hessian``) differentiate the same formula: the coefficients' own
derivative is taken without the rounding barrier (which has none); only first derivatives
carry the bit-for-bit guarantee.
"""

from __future__ import annotations

import functools
import weakref

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

from . import buckets, intersect

OUTPUTS = ("t", "u", "v")
INPUTS = ("origin", "direction", "v0", "v1", "v2")


def hit(trace, bvh, origins, directions, tmin, tmax):
    """``trace(bvh, origins, directions, tmin, tmax)`` (a traversal returning a
    :class:`trail.api.Hit` of the rays' leading shape) with the derivative rule of this module.

    With nothing traced (concrete arrays, no ``jax.grad``/``jit`` around), nothing can be
    differentiated and ``trace`` is called directly: a forward call pays nothing for the rule."""
    if not buckets.is_traced(bvh, origins, directions, tmin, tmax):
        return trace(bvh, origins, directions, tmin, tmax)
    return _hit(trace, bvh, origins, directions, tmin, tmax)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _hit(trace, bvh, origins, directions, tmin, tmax):
    return trace(bvh, origins, directions, tmin, tmax)


def _hit_jvp(trace, primals, tangents):
    bvh, o, d, tmin, tmax = primals
    dbvh, do, dd = tangents[:3]
    res = _hit(trace, bvh, o, d, tmin, tmax)  # the rule again under higher-order derivatives
    lead = np.shape(res.t)
    dtri = dbvh.tri
    if all(isinstance(x, SymbolicZero) for x in (do, dd, dtri)):
        dt, du, dv = (jnp.zeros(lead, res.t.dtype),) * 3
    else:
        order, ids = row_index(bvh.prim)
        rows, jac, ok = jacobian(bvh.tri, order, ids, res.prim.reshape(-1),
                                 jnp.reshape(o, (-1, 3)), jnp.reshape(d, (-1, 3)),
                                 res.t.reshape(-1), res.u.reshape(-1), res.v.reshape(-1))
        flat = lambda x: None if isinstance(x, SymbolicZero) else jnp.reshape(x, (-1, 3))  # noqa: E731
        dt, du, dv = (x.reshape(lead) for x in
                      tangent(jac, ok, flat(do), flat(dd), None if isinstance(dtri, SymbolicZero) else dtri, rows))
    out = res._replace(t=dt, u=du, v=dv, prim=_float0(res.prim))
    for name in ("stats", "record", "n_hits"):
        if getattr(res, name) is not None:
            out = out._replace(**{name: jax.tree_util.tree_map(_float0, getattr(res, name))})
    return res, out


_hit.defjvp(_hit_jvp, symbolic_zeros=True)


def _float0(x):
    return np.zeros(np.shape(x), jax.dtypes.float0)


# ---- which triangle row a primitive id is in ------------------------------------------------

_ROW_INDEX: dict = {}


def row_index(prim):
    """(order, ids): the triangle rows sorted by primitive id (``order`` [P] int32) and the
    sorted ids (``ids`` [P]), so that the row of id ``p`` is ``order[searchsorted(ids, p)]``.

    Traversals report a hit's primitive id, not its row in ``bvh.tri``. For a concrete ``prim``
    this is computed once on the host and kept while the array lives (a refit BVH shares its
    ``prim`` with the BVH it came from, so a training loop sorts it once); for a traced one
    (a BVH passed into the caller's jit) it is an argsort in the caller's program."""
    if buckets.is_traced(prim):
        order = jnp.argsort(prim).astype(jnp.int32)
        return order, prim[order]
    key = id(prim)
    cached = _ROW_INDEX.get(key)
    if cached is not None and cached[0]() is prim:
        return cached[1]
    p = np.asarray(prim)
    order = np.argsort(p, kind="stable").astype(np.int32)
    with jax.ensure_compile_time_eval():  # concrete arrays also inside the caller's jit
        out = (jax.device_put(order), jax.device_put(p[order]))
    try:
        ref = weakref.ref(prim, lambda _, key=key: _ROW_INDEX.pop(key, None))
    except TypeError:  # an object without weak references: not cached
        return out
    _ROW_INDEX[key] = (ref, out)
    return out


# ---- the Jacobian's coefficients (primal) ---------------------------------------------------

_UNIT = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))  # the stand-in for rays without a hit


def jacobian_one(o, d, tri, t, u, v, hit, barrier):
    """The Jacobian of one ray's hit (t, u, v) with respect to (origin, direction, v0, v1, v2):
    ``jac`` [3 outputs, 5 inputs, 3 axes], and ``ok`` (a differentiable hit: ``hit`` and the
    triangle has a plane, n . d != 0, and every coefficient is finite; zeros elsewhere).
    ``barrier(x, zero)``: :func:`trail.intersect.rounded` (no FMA contraction), or the identity
    for the derivative of the coefficients themselves."""
    dt = tri.dtype
    zero = (~hit).astype(jnp.uint64 if dt == jnp.float64 else jnp.uint32)  # 0 where it counts
    tri = jnp.where(hit, tri, jnp.asarray(_UNIT, dt))
    d = jnp.where(hit, d, jnp.asarray((0.0, 0.0, 1.0), dt))
    t, u, v = (jnp.where(hit, x, jnp.zeros((), dt)) for x in (t, u, v))
    e1 = tri[1] - tri[0]
    e2 = tri[2] - tri[0]
    n = _cross(e1, e2, zero, barrier)
    den = _dot(n, d, zero, barrier)
    ok = hit & (den != 0)
    inv = 1.0 / jnp.where(ok, den, jnp.ones((), dt))
    g = barrier(jnp.stack([-n, _cross(e2, d, zero, barrier), _cross(d, e1, zero, barrier)]) * inv, zero)
    w = jnp.stack([jnp.ones((), dt), t, -((1.0 - u) - v), -u, -v])
    jac = barrier(g[:, None, :] * w[None, :, None], zero)
    ok = ok & jnp.all(jnp.isfinite(jac))
    return jnp.where(ok, jac, jnp.zeros((), dt)), ok


def _cross(a, b, zero, barrier):
    r = lambda x: barrier(x, zero)  # noqa: E731
    return jnp.stack([r(a[1] * b[2]) - r(a[2] * b[1]),
                      r(a[2] * b[0]) - r(a[0] * b[2]),
                      r(a[0] * b[1]) - r(a[1] * b[0])])


def _dot(a, b, zero, barrier):
    p = barrier(a * b, zero)
    return (p[0] + p[1]) + p[2]


def _plain(x, zero):
    return x


@jax.custom_jvp
def _coefficients(o, d, tri, t, u, v, hit):
    return jax.vmap(functools.partial(jacobian_one, barrier=intersect.rounded))(o, d, tri, t, u, v, hit)


@_coefficients.defjvp
def _coefficients_jvp(primals, tangents):
    # the bitcast barrier has no derivative: differentiate the same formula without it
    out = _coefficients(*primals)
    f = jax.vmap(functools.partial(jacobian_one, barrier=_plain))
    _, (djac, _) = jax.jvp(f, primals, tangents)
    return out, (djac, _float0(out[1]))


@jax.jit
def jacobian(tri, order, ids, prim, o, d, t, u, v):
    """Per ray (flat [R]): the hit triangle's row in ``tri`` (``rows`` [R], 0 where none), the
    Jacobian ``jac`` [R, 3, 5, 3] (:func:`jacobian_one`) and ``ok`` [R]."""
    p = tri.shape[0]
    at = jnp.clip(jnp.searchsorted(ids, prim), 0, p - 1)
    hit = (prim >= 0) & (ids[at] == prim) & (t < jnp.inf)
    rows = jnp.where(hit, order[at], 0)
    jac, ok = _coefficients(o, d, tri[rows], t, u, v, hit)
    return rows, jac, ok


# ---- the tangent map (linear in the tangents) -------------------------------------------------

rounded_linear_p = Primitive("trail_rounded_linear")
""":func:`trail.intersect.rounded` as a primitive that JAX knows to be linear in ``x`` (``zero``
is a non-linear operand, like the factor of a product by a constant): its tangent and its
transpose are itself, so the rounding barrier stays in the tangent map, in its transpose (the
reverse pass) and under vmap. (``jax.lax.optimization_barrier`` would transpose too, but
XLA's CPU backend removes it before fusion: measured, it did not stop FMA contraction.)"""


def rounded_linear(x, zero):
    """``x`` (a float array), every element rounded on its own: no multiply before it is
    contracted into an add after it. ``zero``: 0 in an unsigned type of x's width (broadcast
    to x's shape), unknown to the compiler."""
    return rounded_linear_p.bind(x, jnp.broadcast_to(zero, jnp.shape(x)))


rounded_linear_p.def_impl(intersect.rounded)
rounded_linear_p.def_abstract_eval(lambda x, zero: x)
mlir.register_lowering(rounded_linear_p, mlir.lower_fun(intersect.rounded, multiple_results=False))


def _rounded_linear_jvp(primals, tangents):
    x, zero = primals
    dx = tangents[0]
    out = rounded_linear_p.bind(x, zero)
    return out, (dx if type(dx) is ad.Zero else rounded_linear_p.bind(dx, zero))


def _rounded_linear_transpose(ct, x, zero):
    assert ad.is_undefined_primal(x) and not ad.is_undefined_primal(zero)
    return [ct if type(ct) is ad.Zero else rounded_linear_p.bind(ct, zero), None]


def _rounded_linear_batch(args, dims):
    size = next(a.shape[d] for a, d in zip(args, dims) if d is not None)
    return rounded_linear_p.bind(*(batching.bdim_at_front(a, d, size) for a, d in zip(args, dims))), 0


ad.primitive_jvps[rounded_linear_p] = _rounded_linear_jvp
ad.primitive_transposes[rounded_linear_p] = _rounded_linear_transpose
batching.primitive_batchers[rounded_linear_p] = _rounded_linear_batch


@jax.jit
def tangent(jac, ok, do, dd, dtri, rows):
    """(dt, du, dv) [R] for tangents of the origins ``do`` and directions ``dd`` [R, 3] and of the
    triangle rows ``dtri`` [P, 3, 3] (each may be None: a zero tangent), from :func:`jacobian`'s
    ``jac`` [R, 3, 5, 3] and ``ok`` [R].

    Linear in the tangents, and the same bits in every program and in its transpose: every
    product of a coefficient with a tangent is rounded on its own on both sides
    (:func:`rounded_linear`; one rounding of the tangent per output, so that in the transpose
    each output's product is rounded before the products of the three outputs are summed), and
    the sums run in a fixed order. Both ends are masked with ``ok`` (so is the transpose's):
    a ray without a derivative gets exactly zero, whatever its tangent or cotangent."""
    zero = (~ok).astype(jnp.uint64 if jac.dtype == jnp.float64 else jnp.uint32)[:, None]
    mask = lambda x: jnp.where(ok[:, None], x, jnp.zeros((), jac.dtype))  # noqa: E731
    xs = [(0, do), (1, dd)]
    if dtri is not None:
        g = dtri[rows]
        xs += [(2, g[:, 0]), (3, g[:, 1]), (4, g[:, 2])]
    xs = [(i, mask(x)) for i, x in xs if x is not None]
    out = []
    for q in range(len(OUTPUTS)):
        acc = None
        for i, x in xs:
            p = rounded_linear(jac[:, q, i] * rounded_linear(x, zero), zero)
            for k in range(3):
                acc = p[:, k] if acc is None else acc + p[:, k]
        out.append(jnp.where(ok, acc, jnp.zeros((), jac.dtype)))
    return tuple(out)
