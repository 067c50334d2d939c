"""The public traversal functions: validation at the Python boundary, vmap, jit.

Every function takes rays as origins/directions of shape [..., 3] (any leading shape, or a
single ray [3]) and returns arrays of the leading shape. Inside, one-ray kernels are vmapped;
a miss is t = +inf, and only here does it become prim = -1.

All static configuration (width via the BVH, stack size, culling, intersector, query kind,
instrumentation) is hashable, so a traversal compiles once per configuration and array shape,
and works under jit, vmap and inside the caller's own jitted code. Array shapes come in a few
buckets (:mod:`trail.buckets`: the BVH and the ray count are padded, the same bits), so the
number of compiled programs grows with the log of the scene and batch sizes, not with the
number of scenes.

Every function is differentiable (``jax.grad``, ``jax.jvp``, ``jax.jacrev``, ...) in the ray
origins, the directions and the BVH's triangle rows: t, u and v of the hit carry the
derivative of the found triangle's intersection, with visibility held fixed
(:mod:`trail.derivatives`).
"""

from __future__ import annotations

import functools
import numbers
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import brute, buckets, derivatives, full_stack, intersect, restart, visit
from . import lanes as lanes_
from .bvh import BVH
from .compressed import CompressedBVH
from .intersect import INTERSECTORS, WATERTIGHT
from .restart import CULLS, MAX_STACK
from .visit import ALL, ANY, CLOSEST, QUERIES, Record, Stats


DEFAULT_LANES = 4096
"""Rays in flight per call on a CPU (``lanes=None``): a call over more rays runs them through this
many persistent lanes (:func:`trail.lanes.run_pool`); ``lanes=0`` runs all rays of a call in
lockstep. Results are the same bits either way. 4096 is the best of 1024/2048/4096/8192 for
bunny, width 6, R(5) on one core of the development VM (``python scripts/lanes_sweep.py``;
docs/performance.md)."""
ACCELERATOR_LANES = 1 << 17
"""The same on a GPU or TPU, where a lane is a thread and more of them hide memory latency."""


def default_lanes() -> int:
    return DEFAULT_LANES if jax.default_backend() == "cpu" else ACCELERATOR_LANES


class Hit(NamedTuple):
    """Closest (or any) hit per ray: t = inf, prim = -1, u = v = 0 on a miss.

    ``stats`` (per-ray :class:`trail.visit.Stats`) when called with ``stats=True``;
    ``record`` (per-ray :class:`trail.visit.Record`) when called with ``record=V > 0``;
    ``n_hits`` (per-ray hit count in [tmin, tmax]) for ``query="all"``."""

    t: jax.Array
    prim: jax.Array
    u: jax.Array
    v: jax.Array
    stats: Optional[Stats] = None
    record: Optional[Record] = None
    n_hits: Optional[jax.Array] = None


def _check_bvh(bvh):
    if not isinstance(bvh, (BVH, CompressedBVH)):
        raise TypeError(f"bvh must be a trail.BVH (from trail.build or trail.from_topology) or a "
                        f"trail.compress(...) of one, got {type(bvh).__name__}")


_warned_downcast = False


def _warn_downcast(dt, dtype):
    """Rays wider than the BVH (float64 arrays for a float32 BVH) are traced in the BVH's dtype:
    said once per process, with how to trace in float64 instead."""
    global _warned_downcast
    if _warned_downcast:
        return
    _warned_downcast = True
    import warnings

    warnings.warn(f"trail: {np.dtype(dt).name} rays for a {np.dtype(dtype).name} BVH are rounded to "
                  f"{np.dtype(dtype).name} and traced in it (said once per process). For float64 "
                  "traversal build the BVH in float64 under jax.enable_x64(): "
                  "trail.build(v, f, dtype=np.float64)", stacklevel=5)


def _check_rays(bvh: BVH, origins, directions, tmin, tmax):
    dtype = bvh.tri.dtype
    # numpy for concrete rays (trail.buckets pads them on the host: no compile per ray count)
    xp = jnp if buckets.is_traced(origins, directions, tmin, tmax) else np
    out = []
    for name, a in (("origins", origins), ("directions", directions)):
        shape = np.shape(a)
        if len(shape) == 0 or shape[-1] != 3:
            raise ValueError(f"{name} must have shape [..., 3], got shape {tuple(shape)}")
        dt = getattr(a, "dtype", None) or np.asarray(a).dtype
        if not jnp.issubdtype(dt, jnp.floating):
            raise ValueError(f"{name} has dtype {dt}: rays must be floating point")
        if getattr(a, "dtype", None) is not None and np.dtype(dt).itemsize > np.dtype(dtype).itemsize:
            _warn_downcast(dt, dtype)
        out.append(xp.asarray(a, dtype))
    o, d = out
    if o.shape != d.shape:
        raise ValueError(f"origins shape {o.shape} differs from directions shape {d.shape}")
    lead = o.shape[:-1]
    bounds = []
    for name, b, default in (("tmin", tmin, 0.0), ("tmax", tmax, np.inf)):
        b = default if b is None else b
        shape = np.shape(b)
        if shape not in ((), lead):
            raise ValueError(f"{name} must be a scalar or have shape {lead}, got shape {tuple(shape)}")
        dt = getattr(b, "dtype", None) or np.asarray(b).dtype
        if not (jnp.issubdtype(dt, jnp.floating) or jnp.issubdtype(dt, jnp.integer)):
            raise ValueError(f"{name} has dtype {dt}: expected a real number")
        bounds.append(xp.broadcast_to(xp.asarray(b, dtype), lead))
    return o, d, bounds[0], bounds[1]


def _check_choice(name, value, choices):
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not one of {choices}")


def _check_stack_size(k):
    if isinstance(k, bool) or not isinstance(k, numbers.Integral) or not 0 <= k <= MAX_STACK:
        raise ValueError(f"stack_size={k!r} must be an integer in 0...{MAX_STACK}")
    return int(k)


def _check_record(record):
    if isinstance(record, bool) or not isinstance(record, numbers.Integral) or record < 0:
        raise ValueError(f"record={record!r} must be a non-negative integer (leaves to record per ray)")
    return int(record)


def _cpu_has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " avx512f" in line for line in f)
    except OSError:
        return False


COMPILER_OPTIONS = {"xla_cpu_copy_insertion_use_region_analysis": True}
"""XLA options of the public traversal's programs (and the property harness's), for these programs
alone: the process's other programs keep XLA's defaults. On a CPU with AVX-512,
``xla_cpu_prefer_vector_width=512`` too. Measured on bunny R(5) (``python scripts/compiler_options.py``):
1.21-1.28x the rays per CPU-second of the defaults, the same bits (tests/test_traversal.py holds
them to the defaults' bits), and a shorter first compile; ``xla_cpu_use_fusion_emitters=False``
was 0.5x. Inside a caller's own jit (or vmap, grad, shard_map) the caller's program and options
hold: see :func:`program`."""
if _cpu_has_avx512():  # DebugOptions fields: other backends accept and ignore them
    COMPILER_OPTIONS["xla_cpu_prefer_vector_width"] = 512


try:  # the one JAX internal read here: which trace is current (resolved once, not per call)
    from jax._src import core as _jax_core
except ImportError:  # pragma: no cover
    _jax_core = None


def _at_top_level(*args) -> bool:
    """Whether a jit called now is a top-level program (one that may carry ``compiler_options``):
    no transformation is tracing (not the caller's jit, vmap, grad or shard_map) and no argument
    is a tracer. JAX refuses ``compiler_options`` on a jit staged into another program. A JAX
    without these internals gets the safe answer, False (the plain program)."""
    if _jax_core is None or buckets.is_traced(args):
        return False
    trace = getattr(getattr(_jax_core, "trace_ctx", None), "trace", None)
    eval_trace = getattr(_jax_core, "EvalTrace", None)
    return eval_trace is not None and isinstance(trace, eval_trace)


def program(fun=None, **jit_kwargs):
    """``jax.jit(fun, **jit_kwargs)`` that compiles with :data:`COMPILER_OPTIONS` when it is
    called as a program of its own, and as a plain jit (the caller's program and options hold)
    when it is called inside the caller's jit, vmap, grad or shard_map."""
    if fun is None:
        return functools.partial(program, **jit_kwargs)
    top = jax.jit(fun, compiler_options=COMPILER_OPTIONS, **jit_kwargs)
    nested = jax.jit(fun, **jit_kwargs)

    @functools.wraps(fun)
    def call(*args, **kwargs):
        return (top if _at_top_level(args, kwargs) else nested)(*args, **kwargs)

    call.top, call.nested = top, nested
    call.lower = top.lower  # ahead-of-time lowering (scripts/step_profile.py): the top-level program
    call._cache_size = lambda: top._cache_size() + nested._cache_size()

    def clear_cache():
        top.clear_cache()
        nested.clear_cache()

    call.clear_cache = clear_cache
    return call


@program(static_argnames=("algorithm", "k", "cull", "intersector", "query", "stats", "record",
                          "lanes", "iterations"))
def _trace(bvh, o, d, tmin, tmax, roots=None, *, algorithm, k, cull, intersector, query, stats,
           record, lanes, iterations=None):
    """The traversal program. ``roots`` (optional, int32 of the rays' leading shape): each ray's
    root node row, for a forest (many trees in one BVH's arrays, :class:`trail.visit.Rooted`),
    with ``iterations`` one tree's iteration cap; None: every ray starts at the root."""
    lead = o.shape[:-1]
    flat = [x.reshape(-1, 3) for x in (o, d)] + [x.reshape(-1) for x in (tmin, tmax)]
    dt = flat[0].dtype
    if roots is None:
        make_ray = intersect.make_ray
    else:
        flat.append(roots.reshape(-1).astype(jnp.int32))

        def make_ray(o1, d1, tmin1, tmax1, root1):
            return visit.Rooted(intersect.make_ray(o1, d1, tmin1, tmax1), root1)
    if algorithm == "brute":
        if roots is not None:
            raise ValueError("brute force has no tree: it takes no roots")

        def one(o1, d1, tmin1, tmax1):
            ray = intersect.make_ray(o1, d1, tmin1, tmax1)
            return full_stack.Trace(visit.Query(brute.trace(bvh, ray, intersector=intersector),
                                                jnp.asarray(0, jnp.int32)), None, None)
        tr = jax.vmap(one)(*flat)
    else:
        if algorithm == "full":
            kern = full_stack.kernel(bvh, cull=cull, intersector=intersector, query=query,
                                     record=record, iterations=iterations, dtype=dt)
        else:
            kern = restart.kernel(bvh, capacity=k, cull=cull, intersector=intersector,
                                  query=query, record=record, iterations=iterations, dtype=dt)
        if lanes == 0:  # _run sets 0 when the call has no more rays than lanes
            tr = jax.vmap(lambda *r: lanes_.run_one(kern, make_ray(*r)))(*flat)
        else:
            tr = lanes_.run_pool(kern, make_ray, tuple(flat), lanes)
    best = tr.query.best
    miss = best.t == jnp.inf
    res = Hit(
        t=best.t.reshape(lead),
        prim=jnp.where(miss, -1, best.prim).astype(jnp.int32).reshape(lead),
        u=jnp.where(miss, 0, best.u).reshape(lead),
        v=jnp.where(miss, 0, best.v).reshape(lead),
        stats=jax.tree_util.tree_map(lambda x: x.reshape(lead), tr.stats) if stats else None,
        record=jax.tree_util.tree_map(lambda x: x.reshape(lead + x.shape[1:]), tr.record)
        if record else None,
        n_hits=tr.query.n_hits.reshape(lead) if query == ALL else None,
    )
    return res


def _check_lanes(lanes):
    if lanes is None:
        return default_lanes()
    if isinstance(lanes, bool) or not isinstance(lanes, numbers.Integral) or lanes < 0:
        raise ValueError(f"lanes={lanes!r} must be None (default), 0 (all rays in lockstep) or a "
                         "positive number of rays in flight")
    return int(lanes)


def _run(bvh, origins, directions, tmin, tmax, *, algorithm, k=0, cull="none",
         intersector=WATERTIGHT, query=CLOSEST, stats=False, record=0, lanes=None):
    _check_bvh(bvh)
    _check_choice("intersector", intersector, INTERSECTORS)
    _check_choice("query", query, QUERIES)
    record = _check_record(record)
    o, d, t0, t1 = _check_rays(bvh, origins, directions, tmin, tmax)
    lanes = _check_lanes(lanes)
    # bounded compiles: a few bucket shapes of BVH and rays (trail.buckets), the same bits
    bvh = buckets.bucket(bvh)
    trace = functools.partial(_bucketed, algorithm=algorithm, k=k, cull=cull, intersector=intersector,
                              query=query, stats=bool(stats), record=record, lanes=lanes)
    return derivatives.hit(trace, bvh, o, d, t0, t1)  # differentiable in o, d and bvh.tri


def _bucketed(bvh, o, d, t0, t1, roots=None, *, lanes, **static):
    """:func:`_trace` on rays padded into their bucket (concrete rays; traced ones, or any ray
    of a traced BVH, are traced as they are: the caller's program fixes the shapes).
    ``roots``: see :func:`_trace` (padded rays start at row 0)."""
    if buckets.is_traced(bvh):
        unpad = lambda res: res  # noqa: E731
    else:
        r = int(np.prod(o.shape[:-1], dtype=np.int64))
        (o, d, t0, t1), unpad = buckets.rays(o, d, t0, t1)
        if roots is not None and not buckets.is_traced(roots):
            flat = np.zeros(o.shape[0], np.int32)
            flat[:r] = np.asarray(roots, np.int32).reshape(r)
            roots = jax.device_put(flat)
    if int(np.prod(o.shape[:-1])) <= lanes:
        lanes = 0  # one lockstep call either way: one compile, not two
    return unpad(_trace(bvh, o, d, t0, t1, roots, lanes=lanes, **static))


def closest_hit(bvh: BVH, origins, directions, *, stack_size: int = 5, tmin=None, tmax=None,
                cull: str = "none", intersector: str = WATERTIGHT, stats: bool = False,
                record: int = 0, lanes: Optional[int] = None) -> Hit:
    """Closest hit of each ray with the restart-trail traversal R(k), k = ``stack_size``.

    origins, directions: [..., 3] floating arrays (cast to the BVH's dtype: float64 rays for a
    float32 BVH are rounded to float32, with one warning per process); tmin, tmax:
    scalars or [...] (default 0 and +inf). cull: "none", "distance" or "parent" (the paper's
    two stack-culling variants). intersector: "watertight" (default) or "moller-trumbore".
    lanes: rays in flight (None: :func:`default_lanes`; 0: all rays of the call in lockstep;
    the same bits either way, see :mod:`trail.lanes`). ``bvh`` may also be a
    :func:`trail.compress`-ed one. Returns :class:`Hit` of shape [...]; ties in t go to the
    smaller primitive id.
    """
    k = _check_stack_size(stack_size)
    _check_choice("cull", cull, CULLS)
    return _run(bvh, origins, directions, tmin, tmax, algorithm="restart", k=k, cull=cull,
                intersector=intersector, stats=stats, record=record, lanes=lanes)


def closest_hit_full_stack(bvh: BVH, origins, directions, *, cull: bool = False, tmin=None,
                           tmax=None, intersector: str = WATERTIGHT, stats: bool = False,
                           record: int = 0, lanes: Optional[int] = None) -> Hit:
    """Closest hit with the reference full-stack traversal F (``cull=True``: F+cull)."""
    if not isinstance(cull, bool):
        raise ValueError(f"cull={cull!r} must be True or False for the full-stack traversal")
    return _run(bvh, origins, directions, tmin, tmax, algorithm="full", cull=cull,
                intersector=intersector, stats=stats, record=record, lanes=lanes)


def any_hit(bvh: BVH, origins, directions, *, stack_size: Optional[int] = 5, tmin=None, tmax=None,
            intersector: str = WATERTIGHT, stats: bool = False, record: int = 0,
            lanes: Optional[int] = None) -> Hit:
    """Some hit in [tmin, tmax] per ray (shadow rays): stops at the first leaf with a hit.
    ``stack_size=None`` uses the full-stack traversal F. ``hit.prim >= 0`` means occluded;
    the hit returned is the closest one within the first leaf that has one, so it is the same
    for R(k) and F (they visit leaves in the same order for a fixed interval)."""
    if stack_size is None:
        return _run(bvh, origins, directions, tmin, tmax, algorithm="full", cull=False,
                    intersector=intersector, query=ANY, stats=stats, record=record, lanes=lanes)
    k = _check_stack_size(stack_size)
    return _run(bvh, origins, directions, tmin, tmax, algorithm="restart", k=k, cull="none",
                intersector=intersector, query=ANY, stats=stats, record=record, lanes=lanes)


def all_hits(bvh: BVH, origins, directions, *, stack_size: Optional[int] = 5, tmin=None,
             tmax=None, intersector: str = WATERTIGHT, stats: bool = False, record: int = 0,
             lanes: Optional[int] = None) -> Hit:
    """Every hit in the fixed interval [tmin, tmax]: ``n_hits`` counts them, t/prim is the
    closest. Nothing shrinks the interval, so R(k) visits exactly F's leaves in F's order.
    With the watertight test a ray through a shared edge or vertex is counted once, so over
    [0, inf) from a point off a closed mesh the count is odd inside and even outside
    (docs/watertightness.md: where that holds, and where a mesh's T-junctions, non-manifold
    edges or duplicated faces count a crossing more than once)."""
    if stack_size is None:
        return _run(bvh, origins, directions, tmin, tmax, algorithm="full", cull=False,
                    intersector=intersector, query=ALL, stats=stats, record=record, lanes=lanes)
    k = _check_stack_size(stack_size)
    return _run(bvh, origins, directions, tmin, tmax, algorithm="restart", k=k, cull="none",
                intersector=intersector, query=ALL, stats=stats, record=record, lanes=lanes)


def closest_hit_brute_force(bvh: BVH, origins, directions, *, tmin=None, tmax=None,
                            intersector: str = WATERTIGHT) -> Hit:
    """Every ray against every triangle: the same triangle test and tie-break, no BVH."""
    return _run(bvh, origins, directions, tmin, tmax, algorithm="brute", intersector=intersector,
                lanes=0)
