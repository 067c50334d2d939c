"""Traversals for the property harness: many small trees, a handful of compiled programs.

Every generated tree is padded into a bucket (16-wide node rows, node and triangle counts rounded
up to a power of two) and its rays into a bucket of ray counts; the tree's true width N and the
stack size k are passed as traced int32 values, so one compiled R(k) serves every N in 2...16 and
every k in 0...32. This is the one body of the public functions' kernels (the per-slot tables,
the tuple ring of capacity 32); only the static-vs-traced status of N, k, the culling variant
and the query differs. tests/test_traversal.py::test_property_public_path_equals_harness_driver
holds the public path to it bit for bit.
"""

from __future__ import annotations

import contextlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from trail import brute, buckets, full_stack, intersect, restart, visit
from trail.api import program
from trail.bvh import BVH, MAX_LEAF, MAX_TRAIL_WORDS, MAX_WIDTH, next_bucket, pad
from trail.restart import CULLS, MAX_STACK


class Result(NamedTuple):
    """Per-ray numpy results of one traversal (miss: t = inf, prim = -1)."""

    t: np.ndarray
    prim: np.ndarray
    u: np.ndarray
    v: np.ndarray
    n_hits: np.ndarray
    stats: visit.Stats  # numpy arrays
    leaves: np.ndarray  # [R, capacity] visited leaf ids (first triangle row), -1 past the end
    n_leaves: np.ndarray  # [R]


RECORD = 64  # visit-record capacity; properties only judge rays whose record did not overflow


# (small, large) bucket sizes: generated trees fit the small one unless they are deep chains;
# anything bigger (BVHs built from real meshes) goes to the next power of two.
NODE_BUCKETS = (32, 256)
TRIANGLE_BUCKETS = (64,)
DEPTH_BUCKETS = (16, 256)
LEAF_BUCKETS = (4, 16)  # triangles per leaf: generated trees hold <= 4 (strategies' default)


def _bucket_of(n: int, buckets) -> int:
    for b in buckets:
        if n <= b:
            return b
    return next_bucket(n)


def _small(bvh: BVH) -> bool:
    return bvh.num_nodes <= NODE_BUCKETS[0] and bvh.depth <= DEPTH_BUCKETS[0]


def bucket(bvh: BVH) -> BVH:
    """Pad a BVH into the harness's layout: 16 slots, node and triangle rows in a few buckets
    (a small class for most generated trees, a large one for deep chains)."""
    nodes = NODE_BUCKETS[0] if _small(bvh) else _bucket_of(max(bvh.num_nodes, NODE_BUCKETS[1]), NODE_BUCKETS)
    return pad(bvh, width=MAX_WIDTH, nodes=nodes,
               triangles=_bucket_of(bvh.num_triangles, TRIANGLE_BUCKETS))


def _depth_bucket(bvh: BVH) -> int:
    return DEPTH_BUCKETS[0] if _small(bvh) else _bucket_of(max(bvh.depth, DEPTH_BUCKETS[1]), DEPTH_BUCKETS)


@program(static_argnames=("algorithm", "intersector", "record", "depth", "max_leaf", "variant"))
def _run(lo, hi, kind, index, count, tri, prim, o, d, tmin, tmax, width, k, cull, query, *,
         algorithm, intersector, record, depth, variant, max_leaf=MAX_LEAF):
    """cull: traced index into restart.CULLS; query: traced index into visit.QUERIES.
    ``variant`` only labels the compile cache: tests that plant a fault by monkeypatching a
    kernel function run under their own label, so the real kernels' compiles stay cached."""
    bvh = BVH(lo, hi, kind, index, count, tri, prim, width=MAX_WIDTH, depth=depth,
              max_leaf=max_leaf)

    def one(o1, d1, t0, t1):
        ray = intersect.make_ray(o1, d1, t0, t1)
        if algorithm == "brute":
            best = brute.trace(bvh, ray, intersector=intersector)
            n = brute.count(bvh, ray, intersector=intersector)  # the all-hits count it implies
            return full_stack.Trace(visit.Query(best, n), visit.zero_stats(), visit.empty_record(record))
        if algorithm == "full":
            return full_stack.trace(bvh, ray, cull=cull == CULLS.index("distance"), intersector=intersector,
                                    query=query, record=record)
        return restart.trace(bvh, ray, capacity=MAX_STACK, k=k, width=width, cull=cull,
                             intersector=intersector, query=query, record=record,
                             words=MAX_TRAIL_WORDS)

    return jax.vmap(one)(o, d, tmin, tmax)


def trace(bvh: BVH, origins, directions, *, algorithm: str, width: int | None = None, k: int = 0,
          cull: str = "none", query: str = "closest", intersector: str = "watertight",
          tmin=None, tmax=None, record: int = RECORD, padded: BVH | None = None,
          variant: str | None = None) -> Result:
    """Run one traversal on a (small) BVH: algorithm "restart" (R(k)), "full" (F; cull="distance"
    gives F+cull) or "brute". ``padded`` may pass ``bucket(bvh)`` when it is already made."""
    o = np.asarray(origins, np.float32).reshape(-1, 3)
    d = np.asarray(directions, np.float32).reshape(-1, 3)
    r = o.shape[0]
    rb = next_bucket(r, minimum=16)
    t0 = np.broadcast_to(np.asarray(0.0 if tmin is None else tmin, np.float32), (r,))
    t1 = np.broadcast_to(np.asarray(np.inf if tmax is None else tmax, np.float32), (r,))

    pb = bucket(bvh) if padded is None else padded
    n = bvh.width if width is None else width
    tr = _run(pb.lo, pb.hi, pb.kind, pb.index, pb.count, pb.tri, pb.prim,
              *buckets.pad_rays(o, d, t0, t1, rb),
              jnp.asarray(n, jnp.int32), jnp.asarray(k, jnp.int32),
              jnp.asarray(CULLS.index(cull), jnp.int32), jnp.asarray(visit.QUERIES.index(query), jnp.int32),
              algorithm=algorithm, intersector=intersector, record=record,
              variant=_VARIANT[0] if variant is None else variant,
              depth=_depth_bucket(bvh), max_leaf=_bucket_of(bvh.max_leaf, LEAF_BUCKETS))
    tr = jax.tree_util.tree_map(lambda x: np.asarray(x)[:r], tr)
    best = tr.query.best
    miss = best.t == np.inf
    return Result(t=best.t, prim=np.where(miss, -1, best.prim).astype(np.int32),
                  u=np.where(miss, 0, best.u), v=np.where(miss, 0, best.v),
                  n_hits=tr.query.n_hits, stats=tr.stats, leaves=tr.record.leaves,
                  n_leaves=tr.record.n)


_VARIANT = [""]


@contextlib.contextmanager
def compiled_as(label: str):
    """Compile (and cache) every traversal in this block under ``label``: for tests that plant
    a fault by monkeypatching a kernel function, so the real kernels' compiles are neither
    reused for the fault nor poisoned by it (a fault in shared code such as the box test is in
    F too; brute force, which shares only the triangle test, still tells). The harness's
    programs take the label as a static argument; the public program (which the prover runs)
    has none, so its in-memory caches are cleared on entry and on exit: inside, it is traced
    afresh, with the fault; after, afresh without it. (JAX's persistent cache keys a program
    by its HLO, so a fault's program is never served for the real one.)"""
    from trail import api

    old = _VARIANT[0]
    _VARIANT[0] = label
    api._trace.clear_cache()
    try:
        yield
    finally:
        _VARIANT[0] = old
        api._trace.clear_cache()


def compile_count() -> int:
    return _run._cache_size()


class Trail:
    """Trail's own JAX kernels as a :class:`properties.Traversal`: R(k) for k = 0 ... 32, F
    for k = None (F+cull with cull="distance"), every culling variant and query, compared bit
    for bit (the theorems' default implementation; ``trail check --impl
    properties.harness:TRAIL`` is the same as ``trail check``). On arrays that came from a
    trail BVH (:meth:`properties.protocol.Arrays.from_bvh`) it runs that BVH in its padded
    size class, as the theorems always have; other arrays are validated and padded first."""

    culls = CULLS
    queries = visit.QUERIES
    compare = "bitwise"
    t_tolerance = 0.0
    # what the intersector promises (properties.protocol.intersector_of): the watertight test
    # with its tie rule at shared edges and vertices is watertight and counts each crossing of
    # a closed surface once; Moller-Trumbore is neither
    watertight = True
    exactly_once = True
    t_ties = "smaller-prim"

    def __init__(self, intersector: str = "watertight"):
        self.intersector = intersector
        self.watertight = self.exactly_once = intersector == "watertight"

    def __repr__(self):
        return f"Trail(intersector={self.intersector!r})"

    def trace(self, bvh, rays, *, k, cull="none", query="closest") -> Result:
        from trail.bvh import from_arrays

        cache = bvh.cache
        if cache.get("bvh") is None:
            cache["bvh"] = from_arrays(bvh.lo, bvh.hi, bvh.kind, bvh.index, bvh.count, bvh.tri,
                                       bvh.prim, width=bvh.width)
        if cache.get("padded") is None:
            cache["padded"] = bucket(cache["bvh"])
        kw = {} if self.intersector == "watertight" else {"intersector": self.intersector}
        return trace(cache["bvh"], rays.origins, rays.directions,
                     algorithm="full" if k is None else "restart", width=bvh.width,
                     **({} if k is None else {"k": k}), cull=cull, query=query, tmin=rays.tmin,
                     tmax=rays.tmax, padded=cache["padded"], **kw)


TRAIL = Trail()
