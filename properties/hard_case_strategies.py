"""Hypothesis strategies for the hard cases of :mod:`properties.hard_cases`: meshes in hard placements,
rays at shared edges and vertices, from inside, along axes, at box faces, from the surface,
NaN/inf rays, degenerate triangles, and adversarial inputs of the exact edge function.

Conventions follow :mod:`properties.strategies`: the essential argument is positional, every bound
is keyword-only with ``None`` meaning the documented default, errors read ``name=value``, and
everything shrinks towards small, boring cases (one ray, seed 0, the first family listed, the
torus at the identity placement, unit exponents, no poisoned component).

- :func:`placements`: names of :data:`properties.hard_cases.TRANSFORMS`.
- :func:`hard_meshes`: a closed embedded mesh in a placement, float32-rounded, as a
  :class:`HardMesh` (loading and interior points are cached per mesh and placement).
- :func:`hard_rays`: :class:`properties.hard_cases.Rays` for a :class:`HardMesh`, from the families in
  :data:`FAMILIES`.
- :func:`hard_cases`: both together, as a :class:`HardCase`.
- :func:`direction_classes`: the direction classes of
  :func:`properties.hard_cases.direction_rays` (zero, -0, subnormal, tiny components; axis rays).
- :func:`invalid_rays`: float32 rays with NaN / inf / zero / empty-interval defects, built from
  explicit choices (so a failure shrinks to the one defect that matters).
- :func:`edge_quadruples`: float32 (ax, ay, bx, by) whose products ax*by and ay*bx round to the
  same float32 more often than not, at chosen exponents: inputs for
  :func:`trail.intersect.edge_exact`.
- :func:`degenerate_triangles`: float32 [3, 3] zero-area triangles (repeated vertex, collinear
  along an axis, collinear on a general line), with their kind.
- :func:`vertex_fans`: a closed triangle fan around a vertex, seen along a random direction
  through it: rays at the vertex and at the spokes' midpoints.
- :func:`cad_meshes`: a closed CAD-like mesh with T-junctions closed by exactly degenerate
  slivers, coplanar overlaps, duplicated faces and zero-area triangles, placed exactly at an
  offset of 1e2 ... 1e6 extents or a scale of 1e-6 ... 1e6 (:class:`CadMeshCase`);
  :func:`cad_rays`: rays from inside it, at its T-junction vertices and split edges;
  :func:`closed_mesh_cases`: both as a :class:`properties.strategies.Case` (what repro files hold).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Optional

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from . import hard_cases as hc

__all__ = ["CAD_FAMILIES", "CadMeshCase", "FAMILIES", "HardCase", "HardMesh", "cad_meshes",
           "cad_rays", "closed_mesh_case", "closed_mesh_cases", "degenerate_triangles", "edge_quadruples",
           "direction_classes", "hard_cases", "hard_meshes", "hard_rays", "invalid_rays", "placements", "vertex_fans"]

CLOSED_MESHES = ("torus", "box", "fandisk", "featuretype")
FAMILIES = ("inside", "axis", "face", "on-surface", "invalid", "directions")
DEGENERATE_KINDS = ("repeated", "axis-line", "collinear")
MAX_RAYS = 64
POOL = 64  # interior origins cached per mesh and placement


def _choices(name, value, allowed, default):
    if value is None:
        return tuple(default)
    value = (value,) if isinstance(value, str) else tuple(value)
    if not value:
        raise ValueError(f"{name}={value!r} must not be empty")
    bad = [v for v in value if v not in allowed]
    if bad:
        raise ValueError(f"{name}={value!r}: {bad[0]!r} is not one of {tuple(allowed)}")
    return value


def _count_range(min_name, lo, max_name, hi, floor, ceil):
    """:func:`properties.strategies._check_range`, for integers only."""
    from .strategies import _check_range

    for name, v in ((min_name, lo), (max_name, hi)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name}={v!r} must be an integer")
    _check_range(min_name, lo, max_name, hi, floor, ceil)


# --------------------------------------------------------------------------------- meshes

def placements(*, names=None):
    """Names of placements (keys of :data:`properties.hard_cases.TRANSFORMS`), default all of them,
    shrinking to the first ("identity")."""
    return st.sampled_from(_choices("names", names, tuple(hc.TRANSFORMS), tuple(hc.TRANSFORMS)))


@dataclasses.dataclass(frozen=True)
class HardMesh:
    """A closed embedded mesh in a placement. ``vertices`` float64 [V, 3] hold float32 values (what
    the BVH stores); ``faces`` int64 [F, 3]; ``origins`` float64 [POOL, 3] interior points
    (winding number 1, at least 1e-3 of the diagonal from the surface)."""

    name: str
    placement: str
    vertices: np.ndarray = dataclasses.field(repr=False)
    faces: np.ndarray = dataclasses.field(repr=False)
    origins: np.ndarray = dataclasses.field(repr=False)


@functools.lru_cache(maxsize=None)
def _hard_mesh(name: str, placement: str) -> HardMesh:
    from trail import scene

    v, f = scene.load(name)
    v = hc.as_dtype(hc.transform(v, **hc.TRANSFORMS[placement]))
    f = f.astype(np.int64)
    return HardMesh(name, placement, v, f, hc.interior_points(v, f, POOL, seed=0))


def hard_meshes(*, meshes=None, placements_=None):
    """A :class:`HardMesh`: one of ``meshes`` (default the closed embedded meshes torus, box,
    fandisk, featuretype) in one of ``placements_`` (default all of TRANSFORMS). Shrinks to the
    torus at the identity placement."""
    names = _choices("meshes", meshes, CLOSED_MESHES, CLOSED_MESHES)
    where = _choices("placements_", placements_, tuple(hc.TRANSFORMS), tuple(hc.TRANSFORMS))
    return st.builds(_hard_mesh, st.sampled_from(names), st.sampled_from(where))


# --------------------------------------------------------------------------------- rays

def _family_rays(mesh: HardMesh, family: str, n: int, seed: int, classes=None) -> hc.Rays:
    v, f = mesh.vertices, mesh.faces
    if family == "inside":
        return hc.inside_rays(v, f, n, seed=seed, origins=mesh.origins)
    if family == "axis":
        return hc.axis_rays(v, n, seed=seed)
    if family == "face":
        r = hc.face_rays(v, f, n, seed=seed)
        return r if len(r) else hc.axis_rays(v, n, seed=seed)
    if family == "on-surface":
        return hc.surface_origin_rays(v, f, n, seed=seed)
    if family == "directions":
        return hc.direction_rays(v, f, n, seed=seed, origins=mesh.origins, classes=classes)
    return hc.invalid_rays(v, n, seed=seed)


def direction_classes(*, classes=None):
    """A non-empty tuple of direction classes (:data:`properties.hard_cases.DIRECTION_CLASSES`:
    "zero", "signed-zero", "denormal", "tiny", "axis"; default all of them to draw from), in that
    order, for :func:`properties.hard_cases.direction_rays`. Shrinks to ("zero",)."""
    names = _choices("classes", classes, hc.DIRECTION_CLASSES, hc.DIRECTION_CLASSES)
    return st.sets(st.sampled_from(names), min_size=1).map(
        lambda chosen: tuple(c for c in names if c in chosen))


@st.composite
def hard_rays(draw, mesh: HardMesh, *, families=None, min_rays: Optional[int] = None,
              max_rays: Optional[int] = None, max_seed: Optional[int] = None):
    """:class:`properties.hard_cases.Rays` for ``mesh``: between ``min_rays`` (default 1) and
    ``max_rays`` (default 64) rays, each batch of one family drawn from ``families`` (default
    :data:`FAMILIES`: "inside" thirds random / at vertices / at edge midpoints, "axis", "face",
    "on-surface", "invalid", "directions" = :func:`properties.hard_cases.direction_rays` in the
    classes :func:`direction_classes` draws) with a generator seed in [0, ``max_seed``] (default
    2^31 - 1). Several families may be concatenated; shrinks to one ray of the first family with
    seed 0."""
    fams = _choices("families", families, FAMILIES, FAMILIES)
    lo = 1 if min_rays is None else min_rays
    hi = MAX_RAYS if max_rays is None else max_rays
    _count_range("min_rays", lo, "max_rays", hi, 1, 1 << 20)
    top = 2**31 - 1 if max_seed is None else max_seed
    _count_range("max_seed", 0, "max_seed", top, 0, 2**63 - 1)
    n = draw(st.integers(lo, hi))
    parts = draw(st.lists(st.sampled_from(fams), min_size=1, max_size=min(3, n)))
    sizes = [n // len(parts) + (1 if i < n % len(parts) else 0) for i in range(len(parts))]
    batches = [_family_rays(mesh, fam, size, draw(st.integers(0, top)),
                            draw(direction_classes()) if fam == "directions" else None)
               for fam, size in zip(parts, sizes)]
    return hc.concat(*batches)


@dataclasses.dataclass
class HardCase:
    """A hard mesh and rays for it."""

    mesh: HardMesh
    rays: hc.Rays

    def describe(self) -> str:
        """A reproduction with exact floats (hex) that can be pasted into a test."""
        r = self.rays
        hexes = lambda a: [[float(x).hex() for x in row] for row in np.asarray(a).reshape(len(r), -1)]  # noqa: E731
        return (f"mesh={self.mesh.name!r}, placement={self.mesh.placement!r}\n"
                f"kinds = {[hc.KINDS[k] for k in r.kind]}\n"
                f"origins = {hexes(r.origins)}\ndirections = {hexes(r.directions)}\n"
                f"tmin = {[float(x).hex() for x in r.tmin]}\ntmax = {[float(x).hex() for x in r.tmax]}")


@st.composite
def hard_cases(draw, *, meshes=None, placements_=None, families=None,
               max_rays: Optional[int] = None):
    """A :class:`HardCase`: :func:`hard_meshes` then :func:`hard_rays` with the given bounds."""
    mesh = draw(hard_meshes(meshes=meshes, placements_=placements_))
    return HardCase(mesh, draw(hard_rays(mesh, families=families, max_rays=max_rays)))


# --------------------------------------------------------------------------------- invalid rays

DEFECTS = ("nan-origin", "inf-origin", "nan-direction", "inf-direction", "zero-direction",
           "nan-tmin", "nan-tmax", "tmin-above-tmax", "all-nan")
_BAD = (np.nan, np.inf, -np.inf)


@st.composite
def invalid_rays(draw, *, min_rays: Optional[int] = None, max_rays: Optional[int] = None,
                 defects=None, magnitude: Optional[float] = None):
    """(origins [R, 3], directions [R, 3], tmin [R], tmax [R], defects tuple[str]) float32 rays,
    each with one defect from ``defects`` (default :data:`DEFECTS`) that makes trail (and Embree)
    treat it as invalid: every one must miss at no traversal cost. Finite parts are float32 in
    [-``magnitude``, ``magnitude``] (default 1e3). Shrinks to one NaN origin component."""
    lo = 1 if min_rays is None else min_rays
    hi = 8 if max_rays is None else max_rays
    _count_range("min_rays", lo, "max_rays", hi, 1, 1 << 16)
    kinds = _choices("defects", defects, DEFECTS, DEFECTS)
    m = 1e3 if magnitude is None else float(magnitude)
    if not (np.isfinite(m) and m > 0):
        raise ValueError(f"magnitude={magnitude!r} must be a finite positive number")
    coord = st.floats(-m, m, width=32, allow_nan=False, allow_infinity=False)
    n = draw(st.integers(lo, hi))
    o = np.zeros((n, 3), np.float32)
    d = np.zeros((n, 3), np.float32)
    t0 = np.zeros(n, np.float32)
    t1 = np.full(n, np.inf, np.float32)
    out = []
    for i in range(n):
        o[i] = draw(st.tuples(coord, coord, coord))
        d[i] = draw(st.tuples(coord, coord, coord))
        if not d[i].any():
            d[i, 2] = 1.0
        defect = draw(st.sampled_from(kinds))
        c = draw(st.integers(0, 2))
        bad = draw(st.sampled_from(_BAD))
        if defect == "nan-origin":
            o[i, c] = np.nan
        elif defect == "inf-origin":
            o[i, c] = bad if np.isinf(bad) else np.inf
        elif defect == "nan-direction":
            d[i, c] = np.nan
        elif defect == "inf-direction":
            d[i, c] = bad if np.isinf(bad) else -np.inf
        elif defect == "zero-direction":
            d[i] = np.where(draw(st.tuples(st.booleans(), st.booleans(), st.booleans())), -0.0, 0.0)
        elif defect == "nan-tmin":
            t0[i] = np.nan
        elif defect == "nan-tmax":
            t1[i] = np.nan
        elif defect == "tmin-above-tmax":
            a = draw(st.floats(0, m, width=32))
            t0[i], t1[i] = np.nextafter(np.float32(a), np.float32(np.inf)), np.float32(a)
        else:
            o[i] = d[i] = np.nan
        out.append(defect)
    return o, d, t0, t1, tuple(out)


# --------------------------------------------------------------------------------- edge function

@st.composite
def edge_quadruples(draw, *, min_exponent: Optional[int] = None,
                    max_exponent: Optional[int] = None, allow_zero: bool = True):
    """(ax, ay, bx, by) float32 scalars, usually with fl(ax*by) == fl(ay*bx) although the exact
    products differ (the case the exact fallback of the watertight test exists for): ax, ay, bx
    have significands in [1, 2) and random signs, by is fl(ay*bx/ax) nudged by -2 ... 2 ulps;
    the x pair and the y pair are scaled by 2^kx, 2^ky with kx, ky in [``min_exponent``,
    ``max_exponent``] (default -30 ... 30: every product stays >= 2^-60, inside the range where
    :func:`trail.intersect.edges_exact` is exact; beyond it, it may answer 0, never a wrong sign).
    With ``allow_zero`` one coordinate may be 0. Shrinks to kx = ky = 0, no nudge."""
    lo = -30 if min_exponent is None else min_exponent
    hi = 30 if max_exponent is None else max_exponent
    _count_range("min_exponent", lo, "max_exponent", hi, -120, 120)
    sig = st.floats(1, 2, width=32, exclude_max=True)
    ax, ay, bx = (np.float32(draw(sig)) * np.float32(draw(st.sampled_from((1, -1)))) for _ in range(3))
    by = np.float32(np.float64(ay) * np.float64(bx) / np.float64(ax))
    for _ in range(abs(nudge := draw(st.integers(-2, 2)))):
        by = np.nextafter(by, np.float32(np.inf if nudge > 0 else -np.inf))
    kx, ky = draw(st.integers(lo, hi)), draw(st.integers(lo, hi))
    q = [np.float32(np.float64(ax) * 2.0 ** kx), np.float32(np.float64(ay) * 2.0 ** ky),
         np.float32(np.float64(bx) * 2.0 ** kx), np.float32(np.float64(by) * 2.0 ** ky)]
    if allow_zero and draw(st.integers(0, 7)) == 0:
        q[draw(st.integers(0, 3))] = np.float32(0)
    return tuple(q)


# --------------------------------------------------------------------------------- degenerate

@st.composite
def degenerate_triangles(draw, *, kinds=None, max_coordinate: Optional[int] = None):
    """(triangle float32 [3, 3], kind): a zero-area triangle on an integer grid (coordinates in
    [-``max_coordinate``, ``max_coordinate``], default 64, so every construction is exact):
    "repeated" (two equal vertices; never hit, by any ray), "axis-line" (three distinct points on
    a line parallel to a coordinate axis; never hit by rays whose dominant axis is another one),
    "collinear" (three distinct points a, a + s, a + 2s on a general line; after the watertight
    shear's rounding this can be a sliver that is hit). ``kinds`` default all; shrinks to
    "repeated" at the origin."""
    ks = _choices("kinds", kinds, DEGENERATE_KINDS, DEGENERATE_KINDS)
    m = 64 if max_coordinate is None else max_coordinate
    _count_range("max_coordinate", 1, "max_coordinate", m, 1, 1 << 20)
    kind = draw(st.sampled_from(ks))
    c = st.integers(-m, m)
    a = np.array(draw(st.tuples(c, c, c)), np.float64)
    if kind == "repeated":
        b = np.array(draw(st.tuples(c, c, c)), np.float64)
        tri = np.stack([a, a, b])
    else:
        step = st.integers(1, max(1, m // 2)).map(float)
        if kind == "axis-line":
            s = np.zeros(3)
            s[draw(st.integers(0, 2))] = draw(step) * draw(st.sampled_from((1, -1)))
        else:
            s = np.array([draw(step) * draw(st.sampled_from((1, -1))) for _ in range(3)])
        tri = np.stack([a, a + s, a + 2 * s])
    return tri.astype(np.float32), kind


# --------------------------------------------------------------------------------- fans

@st.composite
def vertex_fans(draw, *, min_spokes: Optional[int] = None, max_spokes: Optional[int] = None):
    """(triangles float64 [m, 3, 3], origins [1 + m, 3], directions [1 + m, 3], all float32
    values): a closed fan (:func:`properties.hard_cases.fan`) of m spokes (``min_spokes`` ...
    ``max_spokes``, default 3 ... 8) around a centre in [-64, 64]^3, seen along a random
    direction: the first ray aimed at the centre (origin nudged so that origin + direction is the
    centre where float32 allows), one ray aimed at each spoke's midpoint. The rim winds once
    around the centre seen along the direction, each angle between neighbouring spokes in
    (0.05, pi - 0.05), at radii 1 ... 16 and heights along the direction up to the radius; the
    fan covers its centre (:func:`properties.hard_cases.fan_covers`) or is redrawn. Shrinks to a
    regular triangle fan seen along (0, 0, 1)."""
    lo = 3 if min_spokes is None else min_spokes
    hi = 8 if max_spokes is None else max_spokes
    _count_range("min_spokes", lo, "max_spokes", hi, 3, 64)
    m = draw(st.integers(lo, hi))
    unit = st.floats(-1, 1, allow_nan=False)
    c = hc.as_dtype(np.array([draw(st.floats(-64, 64, allow_nan=False)) for _ in range(3)]))
    d = np.array([draw(unit) for _ in range(2)] + [1.0])
    d = d[np.roll(np.arange(3), draw(st.integers(0, 2)))] * draw(st.sampled_from((1.0, -1.0)))
    d *= draw(st.floats(1, 32))
    gaps = np.array([draw(st.floats(0.05, np.pi - 0.05)) for _ in range(m)])
    gaps = gaps / gaps.sum() * 2 * np.pi
    assume(gaps.max() < np.pi - 0.05)
    ang = np.cumsum(gaps) + draw(st.floats(0, 2 * np.pi))
    n = d / np.linalg.norm(d)
    e1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    r = np.array([draw(st.floats(1, 16)) for _ in range(m)])
    h = np.array([draw(st.floats(-1, 1)) for _ in range(m)]) * r
    rim = hc.as_dtype(c + r[:, None] * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
                      + h[:, None] * n)
    tri = hc.fan(c, rim)
    targets = np.concatenate([c[None], hc.as_dtype((c + rim) / 2)])
    o, dirs = hc._aim(hc.as_dtype(targets - d), targets, np.float32, snap=True)
    assume(hc.fan_covers(tri, dirs[0]) and np.any(dirs != 0, axis=1).all())
    return tri, o, dirs


# --------------------------------------------------------------------------------- traversal cases

@dataclasses.dataclass
class HardTraversalCase:
    """A :class:`HardCase` with a BVH over its mesh (``width`` drawn), a short stack size ``k``
    and a culling variant: the input of :func:`properties.theorems.hard_cases_bit_identical`.
    ``padded`` is the BVH in the harness's shared mesh layout (16 wide, 16384 rows)."""

    mesh: str  # "name/placement"
    width: int
    k: int
    cull: str
    rays: hc.Rays = dataclasses.field(repr=False)
    hard: HardMesh = dataclasses.field(repr=False)
    bvh: object = dataclasses.field(repr=False, default=None)
    padded: object = dataclasses.field(repr=False, default=None)

    def describe(self) -> str:
        return (f"width={self.width}, k={self.k}, cull={self.cull!r}\n"
                + HardCase(self.hard, self.rays).describe())


_BVH_CACHE: dict = {}


def _hard_bvh(mesh: HardMesh, width: int):
    key = (mesh.name, mesh.placement, width)
    if key not in _BVH_CACHE:
        import trail

        from .strategies import mesh_layout

        bvh = trail.build(mesh.vertices, mesh.faces, width=width)
        _BVH_CACHE[key] = (bvh, mesh_layout(bvh))
    return _BVH_CACHE[key]


@st.composite
def hard_traversal_cases(draw, *, meshes=None, placements_=None, families=None,
                         max_rays: Optional[int] = None, widths=None):
    """A :class:`HardTraversalCase`: :func:`hard_cases` (bounds as there), a width from
    ``widths`` (default every width 2 ... 16), k from :func:`properties.strategies.stack_sizes` and
    a culling variant (none, distance, parent). Shrinks to the torus, width 2, k 0, no culling."""
    from .strategies import stack_sizes

    case = draw(hard_cases(meshes=meshes, placements_=placements_, families=families,
                           max_rays=max_rays))
    ws = _choices("widths", widths, tuple(range(2, 17)), tuple(range(2, 17)))
    width = draw(st.sampled_from(ws))
    k = draw(stack_sizes())
    cull = draw(st.sampled_from(("none", "distance", "parent")))
    bvh, padded = _hard_bvh(case.mesh, width)
    return HardTraversalCase(f"{case.mesh.name}/{case.mesh.placement}", width, k, cull, case.rays,
                             case.mesh, bvh, padded)


# --------------------------------------------------------------------------------- CAD-like meshes

CAD_FAMILIES = ("tjunction", "inside", "directions")
CAD_POOL = 32  # interior origins cached per CAD mesh and placement


@dataclasses.dataclass(frozen=True)
class CadMeshCase:
    """A :func:`properties.hard_cases.cad_mesh` in a placement of
    :data:`properties.hard_cases.PLACEMENTS`: ``vertices`` float64 [V, 3] hold float32 values
    placed exactly (T-junction vertices stay exactly on their split edges), ``origins`` float64
    [CAD_POOL, 3] interior points (winding number 1, at least 1e-3 of the diagonal from the
    surface). ``params`` are :func:`~properties.hard_cases.cad_mesh`'s arguments."""

    params: tuple
    placement: str
    mesh: hc.CadMesh = dataclasses.field(repr=False)
    vertices: np.ndarray = dataclasses.field(repr=False)
    origins: np.ndarray = dataclasses.field(repr=False)

    @property
    def name(self) -> str:
        seed, cells, tj, ov, du, za, skew = self.params
        return (f"cad(seed={seed}, cells={cells}, tjunctions={tj}, overlaps={ov}, duplicates={du}, "
                f"zero_area={za}, skew={skew})")


@functools.lru_cache(maxsize=256)
def _cad_mesh_case(params: tuple, placement: str) -> CadMeshCase:
    seed, cells, tj, ov, du, za, skew = params
    mesh = hc.cad_mesh(seed, cells=cells, tjunctions=tj, overlaps=ov, duplicates=du, zero_area=za,
                       skew=skew)
    v = hc.place(mesh.vertices, placement, lattice=True)
    return CadMeshCase(params, placement, mesh, v, hc.interior_points(v, mesh.faces, CAD_POOL, seed=seed))


@st.composite
def cad_meshes(draw, *, placements_=None, max_cells: Optional[int] = None,
               max_tjunctions: Optional[int] = None, defects: bool = True):
    """A :class:`CadMeshCase`: a closed CAD-like mesh on the integer lattice with up to
    ``max_cells`` (default 2, at most 4) cubes along each axis and up to ``max_tjunctions``
    (default 4) T-junctions closed by exactly degenerate slivers; with ``defects`` also up to one
    coplanar overlap, one duplicated face and one zero-area pair; sheared or not; placed exactly in
    one of ``placements_`` (default every placement of :data:`properties.hard_cases.PLACEMENTS`).
    Shrinks to one cube, no T-junction, no defect, the identity placement."""
    where = _choices("placements_", placements_, tuple(hc.PLACEMENTS), tuple(hc.PLACEMENTS))
    mc = 2 if max_cells is None else max_cells
    _count_range("max_cells", 1, "max_cells", mc, 1, 4)
    mt = 4 if max_tjunctions is None else max_tjunctions
    _count_range("max_tjunctions", 0, "max_tjunctions", mt, 0, 64)
    skew = draw(st.booleans()) if mc <= 4 else False
    cap = min(mc, 2) if skew else mc
    cells = (draw(st.integers(1, cap)), draw(st.integers(1, mc)), draw(st.integers(1, cap)))
    extra = st.integers(0, 1) if defects else st.just(0)
    params = (draw(st.integers(0, 2**16)), cells, draw(st.integers(0, mt)), draw(extra),
              draw(extra), draw(extra), skew)
    return _cad_mesh_case(params, draw(st.sampled_from(where)))


@st.composite
def cad_rays(draw, mesh: CadMeshCase, *, families=None, min_rays: Optional[int] = None,
             max_rays: Optional[int] = None):
    """:class:`properties.hard_cases.Rays` from inside ``mesh``: between ``min_rays`` (default 1)
    and ``max_rays`` (default 32) rays, each batch of one family of ``families`` (default
    :data:`CAD_FAMILIES`: "tjunction" = :func:`properties.hard_cases.tjunction_rays`, exactly at
    T-junction vertices, at points of split edges and just past the vertices; "inside" =
    :func:`properties.hard_cases.inside_rays`, random, at vertices and at edge midpoints;
    "directions" = :func:`properties.hard_cases.direction_rays` in the classes
    :func:`direction_classes` draws: zero, -0, subnormal and tiny components, axis rays, origins
    sharing the target's coordinates). A mesh without T-junctions gets "inside" rays for
    "tjunction". Shrinks to one ray of the first family, seed 0."""
    fams = _choices("families", families, CAD_FAMILIES, CAD_FAMILIES)
    lo = 1 if min_rays is None else min_rays
    hi = 32 if max_rays is None else max_rays
    _count_range("min_rays", lo, "max_rays", hi, 1, 1 << 16)
    n = draw(st.integers(lo, hi))
    parts = draw(st.lists(st.sampled_from(fams), min_size=1, max_size=min(2, n)))
    sizes = [n // len(parts) + (1 if i < n % len(parts) else 0) for i in range(len(parts))]
    v, f, tj = mesh.vertices, mesh.mesh.faces, mesh.mesh.tjunctions
    batches = []
    for fam, size in zip(parts, sizes):
        seed = draw(st.integers(0, 2**31 - 1))
        if fam == "tjunction" and tj.size:
            batches.append(hc.tjunction_rays(v, tj, size, seed=seed, origins=mesh.origins))
        elif fam == "directions":
            batches.append(hc.direction_rays(v, f, size, seed=seed, origins=mesh.origins,
                                             classes=draw(direction_classes())))
        else:
            batches.append(hc.inside_rays(v, f, size, seed=seed, origins=mesh.origins))
    return hc.concat(*batches)


@st.composite
def closed_mesh_cases(draw, *, placements_=None, max_cells: Optional[int] = None,
                      max_tjunctions: Optional[int] = None, families=None,
                      max_rays: Optional[int] = None, widths=None):
    """A :class:`properties.strategies.Case` (the kind a repro file stores) over a
    :func:`cad_meshes` mesh with :func:`cad_rays` from inside it: the BVH is built by
    :func:`trail.build` at a width from ``widths`` (default 2 ... 16), then held as its topology
    (:func:`trail.topology.to_topology`) and rebuilt with :func:`trail.topology.from_topology`, so
    a saved repro replays the same boxes; k from :func:`properties.strategies.stack_sizes`. The
    input of :func:`properties.theorems.rays_from_inside_hit`."""
    from .strategies import stack_sizes

    mesh = draw(cad_meshes(placements_=placements_, max_cells=max_cells,
                           max_tjunctions=max_tjunctions))
    rays = draw(cad_rays(mesh, families=families, max_rays=max_rays))
    ws = _choices("widths", widths, tuple(range(2, 17)), tuple(range(2, 17)))
    return closed_mesh_case(mesh, rays, width=draw(st.sampled_from(ws)), k=draw(stack_sizes()))


def closed_mesh_case(mesh: CadMeshCase, rays: hc.Rays, *, width: int, k: int):
    """The :class:`properties.strategies.Case` of :func:`closed_mesh_cases` for given parts."""
    import trail
    from trail.topology import from_topology, to_topology

    from .strategies import Case

    tree, tri = to_topology(trail.build(mesh.vertices, mesh.mesh.faces, width=width))
    bvh = from_topology(tree, tri, width=width)
    kinds = tuple(f"{hc.KINDS[x]}/inside" for x in rays.kind)
    return Case(width=width, k=k, tree=tree, triangles=np.asarray(tri, np.float32), slack=0.0,
                shape=f"cad/{'x'.join(map(str, mesh.params[1]))}", geometry=f"{mesh.name}@{mesh.placement}",
                origins=rays.origins.astype(np.float32), directions=rays.directions.astype(np.float32),
                tmin=rays.tmin.astype(np.float32), tmax=rays.tmax.astype(np.float32),
                ray_kinds=kinds, bvh=bvh)


SQUARE_MAX_CELLS = 8


@st.composite
def square_cases(draw, *, max_cells: Optional[int] = None, max_rays: Optional[int] = None,
                 widths=None):
    """A :class:`properties.strategies.Case` of the CTS-style tessellated square
    (:func:`properties.hard_cases.conformance_square`): ``cells`` x ``cells`` cells (1 ... up to
    ``max_cells``, default 8) of two triangles each along a random diagonal, vertices at random
    depths (or all coplanar), and up to ``max_rays`` (default 32) consecutive rays of its set
    (through pixel centres, some exactly on a diagonal, every interior grid vertex and edge
    midpoint), each crossing the square exactly once. The BVH as :func:`closed_mesh_case`
    builds it. Shrinks to one cell, one ray, width 2. The input of
    :func:`properties.theorems.conformance_square_hits_once`."""
    from .strategies import stack_sizes

    mc = SQUARE_MAX_CELLS if max_cells is None else max_cells
    _count_range("max_cells", 1, "max_cells", mc, 1, 64)
    hi = 32 if max_rays is None else max_rays
    _count_range("max_rays", 1, "max_rays", hi, 1, 1 << 16)
    cells = draw(st.integers(1, mc))
    pixels = draw(st.sampled_from((cells, 2 * cells, 3, 7)))  # multiples of cells: diagonal ties
    seed, flat = draw(st.integers(0, 2**16)), draw(st.booleans())
    sq = hc.conformance_square(cells, pixels, seed=seed, flat=flat)
    n = len(sq.origins)
    count = draw(st.integers(1, min(hi, n)))
    first = draw(st.integers(0, n - count))
    ws = _choices("widths", widths, tuple(range(2, 17)), tuple(range(2, 17)))
    return square_case(sq, (cells, pixels, seed, flat), slice(first, first + count),
                       width=draw(st.sampled_from(ws)), k=draw(stack_sizes()))


def square_case(sq, params: tuple, rays: slice, *, width: int, k: int):
    """The :class:`properties.strategies.Case` of :func:`square_cases` for given parts."""
    import trail
    from trail.topology import from_topology, to_topology

    from .strategies import Case

    tree, tri = to_topology(trail.build(sq.vertices, sq.faces, width=width))
    bvh = from_topology(tree, tri, width=width)
    kinds = tuple(f"{hc.SQUARE_RAYS[x]}/square" + ("/diagonal" if on else "")
                  for x, on in zip(sq.kind[rays], sq.on_diagonal[rays]))
    n = len(kinds)
    cells, pixels, seed, flat = params
    return Case(width=width, k=k, tree=tree, triangles=np.asarray(tri, np.float32), slack=0.0,
                shape=f"square/{cells}x{cells}",
                geometry=f"square(cells={cells}, pixels={pixels}, seed={seed}, flat={flat}) rays {rays.start}...{rays.stop - 1}",
                origins=sq.origins[rays].astype(np.float32), directions=sq.directions[rays].astype(np.float32),
                tmin=np.zeros(n, np.float32), tmax=np.full(n, np.inf, np.float32), ray_kinds=kinds, bvh=bvh)
