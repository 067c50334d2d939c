"""Hypothesis strategies for wide BVHs, their geometry and rays, as reusable as
``hypothesis.extra.numpy``.

The essential argument is positional; every bound is keyword-only, ``None`` meaning the
documented default. Everything shrinks towards small, boring cases: narrow shallow trees, few
triangles on an integer grid, a single ray along +z.

- :func:`widths`, :func:`stack_sizes`: BVH widths N (2 ... 16) and short-stack sizes k (0 ... 32);
  k is biased towards 0 ... 3, where restarts happen constantly.
- :func:`tree_shapes`: topologies (nested lists, see :mod:`trail.topology`): random recursive,
  chains, balanced, with single-child nodes and empty slots in any position.
- :func:`triangle_sets`: geometry for a tree: random, mesh-like (shared vertices and edges),
  axis-aligned on a coarse grid (triangles on box faces), duplicated or degenerate triangles,
  at scales from 1e-30 to 1e30.
- :func:`ray_sets`: rays for a built BVH: aimed at vertices, edges and interiors, axis-parallel
  or with zero components, from box faces or inside boxes, with cut intervals and NaN/inf.
- :func:`cases`: everything together, as a :class:`Case` ready for the properties.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np
from hypothesis import strategies as st

import trail
from trail.build import FLOAT32_RANGE
from trail.bvh import MAX_LEAF, MAX_WIDTH, MIN_WIDTH, max_depth
from trail.restart import MAX_STACK

__all__ = ["Case", "cases", "ray_sets", "stack_sizes", "tree_shapes", "triangle_sets", "widths"]


def _check_range(name_lo, lo, name_hi, hi, floor, ceil):
    if lo < floor:
        raise ValueError(f"{name_lo}={lo} is below the smallest allowed value {floor}")
    if hi > ceil:
        raise ValueError(f"{name_hi}={hi} is above the largest allowed value {ceil}")
    if lo > hi:
        raise ValueError(f"{name_lo}={lo} is larger than {name_hi}={hi}")


def widths(*, min_width: Optional[int] = None, max_width: Optional[int] = None):
    """BVH widths N in [min_width, max_width] (defaults 2 and 16)."""
    lo = MIN_WIDTH if min_width is None else min_width
    hi = MAX_WIDTH if max_width is None else max_width
    _check_range("min_width", lo, "max_width", hi, MIN_WIDTH, MAX_WIDTH)
    return st.integers(lo, hi)


def stack_sizes(*, min_size: Optional[int] = None, max_size: Optional[int] = None):
    """Short-stack sizes k in [min_size, max_size] (defaults 0 and 32), half of the draws from
    the four smallest: small stacks against deep trees overflow and restart constantly."""
    lo = 0 if min_size is None else min_size
    hi = MAX_STACK if max_size is None else max_size
    _check_range("min_size", lo, "max_size", hi, 0, MAX_STACK)
    return st.one_of(st.integers(lo, min(hi, lo + 3)), st.integers(lo, hi))


SHAPES = ("random", "chain", "balanced")


@st.composite
def tree_shapes(draw, width: int, *, max_nodes: Optional[int] = None,
                max_leaf: Optional[int] = None, max_depth_: Optional[int] = None,
                max_triangles: Optional[int] = None):
    """A topology of the given width: (tree, shape name, number of triangles).

    ``max_nodes`` (default 24) bounds interior nodes of random trees, ``max_leaf`` (default 4)
    triangles per leaf, ``max_depth_`` (default the trail's limit for this width) the depth of
    chains, ``max_triangles`` (default 64) all triangles. Leaves hold consecutive triangle ids
    in depth-first order."""
    if not MIN_WIDTH <= width <= MAX_WIDTH:
        raise ValueError(f"width={width} is outside {MIN_WIDTH}...{MAX_WIDTH}")
    max_nodes = 24 if max_nodes is None else max_nodes
    max_leaf = 4 if max_leaf is None else max_leaf
    _check_range("max_leaf", 1, "max_leaf", max_leaf, 1, MAX_LEAF)
    limit = max_depth(width) if max_depth_ is None else min(max_depth_, max_depth(width))
    max_tri = 64 if max_triangles is None else max_triangles
    shape = draw(st.sampled_from(SHAPES))
    state = {"tri": 0, "nodes": 0}

    def leaf():
        room = max_tri - state["tri"]
        c = draw(st.integers(1, max(1, min(max_leaf, room))))
        ids = tuple(range(state["tri"], state["tri"] + c))
        state["tri"] += c
        return ids

    def slots_used():  # full nodes half of the time: the trail's N-1 counter needs N hit children
        used = draw(st.one_of(st.just(width), st.integers(1, width)))
        order = draw(st.permutations(range(width)))
        return sorted(order[:used]) if draw(st.booleans()) else list(order[:used])

    def random_node(depth):
        state["nodes"] += 1
        node = [None] * width
        for pos in slots_used():
            deeper = (state["nodes"] < max_nodes and depth + 1 < limit
                      and state["tri"] < max_tri - 1 and draw(st.booleans()))
            node[pos] = random_node(depth + 1) if deeper else leaf()
        return node

    def chain():
        length = draw(st.one_of(st.integers(1, 8), st.integers(1, limit)))
        node = [None] * width
        node[draw(st.integers(0, width - 1))] = leaf()
        for _ in range(length - 1):
            parent = [None] * width
            pos = slots_used()
            parent[pos[0]] = node
            for extra in pos[1:]:
                if state["tri"] < max_tri and draw(st.integers(0, 3)) == 0:
                    parent[extra] = leaf()
            node = parent
        return node

    def balanced(depth, levels, fan):
        node = [None] * width
        for pos in range(fan):
            node[pos] = balanced(depth + 1, levels, fan) if depth + 1 < levels else leaf()
        return node

    if shape == "random":
        tree = random_node(0)
    elif shape == "chain":
        tree = chain()
    else:
        fan = draw(st.integers(1, width))
        levels = 1
        while fan ** (levels + 1) * max_leaf <= max_tri and levels < 4 and fan > 1:
            levels += 1
        levels = draw(st.integers(1, levels)) if fan > 1 else 1
        tree = balanced(0, levels, fan)
    return tree, shape, state["tri"]


GEOMETRIES = ("random", "mesh", "grid", "duplicates", "degenerate")
SCALES = (1.0, 1e-6, 1e6, 1e-30, 1e30)
# the scales trail.build accepts in float32 (inside trail.build.FLOAT32_RANGE); the others are
# for trees made by trail.topology.from_topology, which the harness uses at any scale
BUILD_SCALES = tuple(s for s in SCALES if FLOAT32_RANGE[0] <= s <= FLOAT32_RANGE[1])


@st.composite
def triangle_sets(draw, n: int, *, geometry: Optional[str] = None, scale: Optional[float] = None):
    """n triangles [n, 3, 3] float32 and the name of their kind; ``geometry`` one of
    GEOMETRIES (default: drawn), ``scale`` multiplies everything (default: drawn, mostly 1)."""
    kind = draw(st.sampled_from(GEOMETRIES)) if geometry is None else geometry
    if kind not in GEOMETRIES:
        raise ValueError(f"geometry={kind!r} is not one of {GEOMETRIES}")
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if kind == "random":
        size = draw(st.sampled_from((0.05, 0.3, 1.0)))
        centers = rng.uniform(-1, 1, (n, 1, 3))
        tri = centers + rng.normal(0, size, (n, 3, 3))
    elif kind == "mesh":  # a shared vertex pool: shared edges and vertices everywhere
        pool = rng.uniform(-1, 1, (max(3, n // 2 + 2), 3))
        ids = np.stack([rng.choice(len(pool), 3, replace=False) for _ in range(n)])
        tri = pool[ids]
    elif kind == "grid":  # integer grid, one axis constant: on box faces, exact ties
        tri = rng.integers(-2, 3, (n, 3, 3)).astype(np.float64)
        axis = rng.integers(0, 3, n)
        tri[np.arange(n), :, axis] = rng.integers(-2, 3, (n, 1)).astype(np.float64)
    elif kind == "duplicates":  # coincident and coplanar copies
        base = rng.uniform(-1, 1, (max(1, n // 3), 3, 3))
        tri = base[rng.integers(0, len(base), n)]
        flip = rng.random(n) < 0.3
        tri[flip] = tri[flip][:, ::-1]  # same triangle, other winding
    else:  # degenerate: repeated vertices, collinear vertices, mixed with real ones
        tri = rng.uniform(-1, 1, (n, 3, 3))
        which = rng.integers(0, 3, n)
        tri[which == 0, 1] = tri[which == 0, 0]
        mid = which == 1
        tri[mid, 2] = 0.5 * (tri[mid, 0] + tri[mid, 1])
    s = draw(st.one_of(st.just(1.0), st.sampled_from(SCALES))) if scale is None else scale
    return (tri * s).astype(np.float32), kind


@st.composite
def ray_sets(draw, bvh: "trail.BVH", *, min_rays: int = 1, max_rays: Optional[int] = None,
             allow_invalid: bool = True):
    """(origins [R,3], directions [R,3], tmin [R], tmax [R], kinds [R]) float32 rays for a BVH:
    aimed at triangle vertices, edge points or interiors, axis-parallel, with zero direction
    components, from box faces or inside boxes, some with intervals that cut through the scene
    and (``allow_invalid``) some with NaN/inf components."""
    max_rays = 8 if max_rays is None else max_rays
    if min_rays < 1 or max_rays < min_rays:
        raise ValueError(f"min_rays={min_rays} and max_rays={max_rays} need 1 <= min_rays <= max_rays")
    r = draw(st.integers(min_rays, max_rays))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    a = bvh.to_numpy()
    prim_rows = a["prim"] >= 0
    tri = a["tri"][prim_rows].astype(np.float64)
    used = a["kind"] != 0
    lo, hi = a["lo"][used].astype(np.float64), a["hi"][used].astype(np.float64)
    slo, shi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    ext = np.maximum(shi - slo, np.abs(shi) * 1e-3 + 1e-30)
    o = np.empty((r, 3))
    d = np.empty((r, 3))
    tmin = np.zeros(r)
    tmax = np.full(r, np.inf)
    kinds = []
    for i in range(r):
        t = tri[rng.integers(len(tri))].copy()  # origin and target below may be views of t; the
        # invalid-ray step writes NaN into origin, which must not reach the next ray's triangle
        target_kind = draw(st.sampled_from(("vertex", "edge", "interior", "point")))
        if target_kind == "vertex":
            target = t[rng.integers(3)]
        elif target_kind == "edge":
            j = rng.integers(3)
            w = draw(st.sampled_from((0.5, 0.25))) if draw(st.booleans()) else rng.random()
            target = t[j] * (1 - w) + t[(j + 1) % 3] * w
        elif target_kind == "interior":
            target = rng.dirichlet(np.ones(3)) @ t
        else:
            target = rng.uniform(slo - ext, shi + ext)
        origin_kind = draw(st.sampled_from(("outside", "inside", "face", "on-triangle")))
        if origin_kind == "on-triangle":  # hits at t = 0, ties between triangles sharing it
            origin = t[rng.integers(3)] if rng.random() < 0.5 else rng.dirichlet(np.ones(3)) @ t
        elif origin_kind == "outside":
            origin = rng.uniform(slo - 2 * ext, shi + 2 * ext)
        elif origin_kind == "inside":
            b = rng.integers(len(lo))
            origin = rng.uniform(lo[b], hi[b])
        else:  # on a box face of a random node slot
            b = rng.integers(len(lo))
            origin = rng.uniform(lo[b], hi[b])
            ax = rng.integers(3)
            origin[ax] = (lo[b] if rng.random() < 0.5 else hi[b])[ax]
        direction = target - origin
        dir_kind = draw(st.sampled_from(("aimed", "aimed", "axis", "zeroed")))
        if dir_kind == "axis":
            ax = rng.integers(3)
            direction = np.zeros(3)
            direction[ax] = rng.choice((-1.0, 1.0))
            origin = target.copy()
            origin[ax] -= direction[ax] * ext[ax] * 2
        elif dir_kind == "zeroed":
            direction[rng.integers(3)] = 0.0
        if not np.any(direction):
            direction = np.array([0.0, 0.0, 1.0])
        interval = draw(st.sampled_from(("open", "open", "cut", "ends-at-target")))
        with np.errstate(over="ignore"):
            dist = np.linalg.norm(target - origin) / max(np.linalg.norm(direction), 1e-300)
        if interval == "cut":  # a tiny direction makes dist huge: draw within float32's range
            tmin[i], tmax[i] = sorted(rng.uniform(0, float(np.clip(2 * dist, 1e-30, 1e38)), 2))
        elif interval == "ends-at-target":
            tmax[i] = dist
        kind = f"{target_kind}/{origin_kind}/{dir_kind}/{interval}"
        if allow_invalid and draw(st.integers(0, 15)) == 0:
            what = draw(st.sampled_from(("nan-origin", "nan-dir", "inf-origin", "inf-dir", "zero-dir",
                                         "nan-tmax")))
            c = rng.integers(3)
            if what == "nan-origin":
                origin[c] = np.nan
            elif what == "nan-dir":
                direction[c] = np.nan
            elif what == "inf-origin":
                origin[c] = np.inf
            elif what == "inf-dir":
                direction[c] = -np.inf
            elif what == "zero-dir":
                direction[:] = 0.0
            else:
                tmax[i] = np.nan
            kind = what
        o[i], d[i] = origin, direction
        kinds.append(kind)
    with np.errstate(over="ignore", invalid="ignore"):
        return (o.astype(np.float32), d.astype(np.float32), tmin.astype(np.float32),
                tmax.astype(np.float32), tuple(kinds))


@dataclasses.dataclass
class Case:
    """One generated example: a BVH, its topology and geometry, k and rays."""

    width: int
    k: int
    tree: object
    triangles: np.ndarray
    slack: object
    shape: str
    geometry: str
    origins: np.ndarray
    directions: np.ndarray
    tmin: np.ndarray
    tmax: np.ndarray
    ray_kinds: tuple
    bvh: "trail.BVH" = dataclasses.field(repr=False, default=None)

    def describe(self) -> str:
        """A reproduction that can be pasted into a test."""
        np.set_printoptions(floatmode="unique", threshold=10**6)
        try:
            return (f"width={self.width}, k={self.k}, shape={self.shape!r}, geometry={self.geometry!r}\n"
                    f"tree = {self.tree!r}\n"
                    f"triangles = np.array({self.triangles.tolist()!r}, np.float32)\n"
                    f"slack = {self.slack if np.isscalar(self.slack) else np.asarray(self.slack).tolist()!r}\n"
                    f"origins = np.array({self.origins.tolist()!r}, np.float32)\n"
                    f"directions = np.array({self.directions.tolist()!r}, np.float32)\n"
                    f"tmin = np.array({self.tmin.tolist()!r}, np.float32)\n"
                    f"tmax = np.array({self.tmax.tolist()!r}, np.float32)\n"
                    f"ray kinds: {self.ray_kinds}")
        finally:
            np.set_printoptions()


@st.composite
def cases(draw, *, width=None, k=None, max_nodes: Optional[int] = None,
          max_leaf: Optional[int] = None, max_depth: Optional[int] = None,
          max_rays: Optional[int] = None, loose: Optional[bool] = None,
          geometry: Optional[str] = None, allow_invalid: bool = True):
    """A :class:`Case`: width and k drawn jointly with the tree (default strategies
    :func:`widths` and :func:`stack_sizes`; pass ints or strategies to fix them; ``max_depth``
    caps the depth of chains, default the trail's limit), boxes tight or
    (``loose``) inflated by random per-slot slack, so that siblings overlap or nest loosely."""
    n = draw(widths() if width is None else (st.just(width) if isinstance(width, int) else width))
    kk = draw(stack_sizes() if k is None else (st.just(k) if isinstance(k, int) else k))
    tree, shape, p = draw(tree_shapes(n, max_nodes=max_nodes, max_leaf=max_leaf, max_depth_=max_depth))
    tris, kind = draw(triangle_sets(p, geometry=geometry))
    if draw(st.booleans()):  # spatially coherent leaves: sort triangles along an axis
        ax = draw(st.integers(0, 2))
        with np.errstate(over="ignore", invalid="ignore"):
            key = tris.astype(np.float64).mean(axis=1)[:, ax]
        tris = tris[np.argsort(key, kind="stable")]
    loose_boxes = draw(st.booleans()) if loose is None else loose
    slack: object = 0.0
    if loose_boxes:
        from trail.topology import slot_count

        ext = float(np.ptp(tris.astype(np.float64).reshape(-1, 3), axis=0).max()) or 1.0
        s = slot_count(tree)
        seed = draw(st.integers(0, 2**32 - 1))
        frac = np.random.default_rng(seed).uniform(0, 1, (s, 2, 3))
        frac[np.random.default_rng(seed + 1).random((s, 2, 3)) < 0.5] = 0.0
        slack = frac * ext * draw(st.sampled_from((0.01, 0.1, 0.5)))
    from trail.topology import from_topology

    bvh = from_topology(tree, tris, width=n, slack=slack)
    o, d, t0, t1, rk = draw(ray_sets(bvh, max_rays=max_rays, allow_invalid=allow_invalid))
    return Case(width=n, k=kk, tree=tree, triangles=tris, slack=slack, shape=shape, geometry=kind,
                origins=o, directions=d, tmin=t0, tmax=t1, ray_kinds=rk, bvh=bvh)


def one_layout(bvh: "trail.BVH", *, nodes: int = 32, triangles: int = 64, depth: int = 8,
               max_leaf: int = 4) -> "trail.BVH":
    """A generated case's BVH padded into one layout per width (the same tree, the same bits:
    :func:`trail.bvh.pad`), so that the public traversals, which compile per width and bucket,
    compile once for every generated tree of a width (cases with ``max_nodes <= 24``,
    ``max_depth <= 8`` and the default ``max_leaf`` fit; larger ones get the next buckets)."""
    from trail.bvh import next_bucket, pad

    return pad(bvh, nodes=max(nodes, next_bucket(bvh.num_nodes)),
               triangles=max(triangles, next_bucket(bvh.num_triangles)),
               depth=max(depth, bvh.depth), max_leaf=max(max_leaf, bvh.max_leaf))


MESHES = ("bunny", "fandisk", "torus", "box", "featuretype")


@dataclasses.dataclass
class MeshCase:
    """Rays against a BVH built from a real mesh (for the Embree theorem)."""

    mesh: str
    width: int
    k: int
    vertices: np.ndarray
    faces: np.ndarray
    origins: np.ndarray
    directions: np.ndarray
    ray_kind: str
    bvh: "trail.BVH" = dataclasses.field(repr=False, default=None)
    padded: "trail.BVH" = dataclasses.field(repr=False, default=None)

    def describe(self) -> str:
        return (f"mesh={self.mesh!r}, width={self.width}, k={self.k}, rays={self.ray_kind}\n"
                f"origins = np.array({self.origins.tolist()!r}, np.float32)\n"
                f"directions = np.array({self.directions.tolist()!r}, np.float32)")


_MESH_CACHE: dict = {}


def _mesh_bvh(name: str, width: int):
    key = (name, width)
    if key not in _MESH_CACHE:
        from trail import scene

        v, f = scene.load(scene.scene_path(name))
        bvh = trail.build(v, f, width=width)
        _MESH_CACHE[key] = (v, f, bvh, mesh_layout(bvh))
    return _MESH_CACHE[key]


def mesh_layout(bvh):
    """``bvh`` padded to the one layout every real-mesh case shares (16 wide, MESH_BUCKET rows
    or the next power of two): one compiled traversal for all of them."""
    from trail.bvh import pad

    size = max(MESH_BUCKET, 1 << (max(bvh.num_nodes, bvh.num_triangles) - 1).bit_length())
    return pad(bvh, width=MAX_WIDTH, nodes=size, triangles=size)


MESH_BUCKET = 16384


@st.composite
def mesh_cases(draw, *, meshes=None, width=None, k=None, max_rays: Optional[int] = None):
    """A :class:`MeshCase`: one of the embedded meshes (``meshes``, default all of MESHES), a BVH
    built from it (width drawn from 2, 4, 6, 8, 16 unless given), k, and up to ``max_rays``
    (default 32) rays: camera rays, random rays, or rays aimed at random surface points."""
    from properties import rays

    names = MESHES if meshes is None else tuple(meshes)
    name = draw(st.sampled_from(names))
    n = draw(st.sampled_from((2, 4, 6, 8, 16))) if width is None else width
    kk = draw(stack_sizes()) if k is None else k
    v, f, bvh, padded = _mesh_bvh(name, n)
    count = draw(st.integers(1, 32 if max_rays is None else max_rays))
    seed = draw(st.integers(0, 2**31 - 1))
    kind = draw(st.sampled_from(("camera", "random", "aimed")))
    if kind == "camera":
        o, d = rays.camera_rays(v, count, seed=seed)
    elif kind == "random":
        o, d = rays.random_rays(v, count, seed=seed)
    else:
        rng = np.random.default_rng(seed)
        o, _ = rays.random_rays(v, count, seed=seed + 1)
        w = rng.dirichlet(np.ones(3), count)
        d = np.einsum("nk,nkc->nc", w, v[f[rng.integers(0, len(f), count)]]) - o
    return MeshCase(name, n, kk, v, f, o.astype(np.float32), d.astype(np.float32), kind, bvh, padded)
