"""Ray sets for tests and benchmarks, in numpy only, deterministic given a seed.

Every function returns float64 arrays, one row per ray, with unit-length directions:

=============================================  ==============================================
``camera_grid(vertices, width, height)``       origins, directions [H*W, 3]: pixel centres,
                                               row-major, row 0 at the top (image-ready)
``camera_rays(vertices, n, seed=0)``           origins, directions [n, 3]: jittered pixels of
                                               a ~sqrt(n) x sqrt(n) grid (coherent primaries)
``random_rays(vertices, n, seed=)``            origins, directions [n, 3]: incoherent rays
                                               from an inflated bounding box
``surface_rays(vertices, faces, n, seed=)``    origins, directions [n, 3]: diffuse secondary
                                               rays leaving the surface
``shadow_rays(vertices, faces, n, seed=)``     origins, directions [n, 3], tmax [n]: from the
                                               surface toward a point light
=============================================  ==============================================

``vertices`` is [V, 3] and ``faces`` [F, 3] (integer indices), as from :func:`trail.scene.load`.
The same arguments and seed always give bit-identical rays (``numpy.random.default_rng``).
The camera looks at the centre of the mesh's bounding box from the fixed direction ``VIEW``
(front, right, above, with +y up) and frames the bounding sphere in a ``FOV_DEGREES`` field of view.
"""

from __future__ import annotations

import numbers

import numpy as np

VIEW = (0.6, 0.5, 1.0)
"""Direction from the bounding-box centre toward the camera (normalised when used)."""
UP = (0.0, 1.0, 0.0)
FOV_DEGREES = 40.0
"""Vertical field of view of the pinhole camera."""
LIGHT = (-0.5, 1.0, 0.8)
"""Default point light: bounding-box centre + LIGHT * bounding-box diagonal."""
OFFSET = 1e-4
"""Default surface offset, relative to the scene scale max(bbox diagonal, max |coordinate|)."""


# ----------------------------------------------------------------------------- validation

def _count(name, n):
    if isinstance(n, bool) or not isinstance(n, numbers.Integral):
        raise TypeError(f"{name}={n!r} must be an integer")
    if n < 0:
        raise ValueError(f"{name}={n} must be >= 0")
    return int(n)


def _vertices(vertices):
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ValueError(f"vertices must have shape [V, 3] with V >= 1, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices must be finite")
    return v


def _triangles(vertices, faces):
    v = _vertices(vertices)
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape [F, 3] with F >= 1, "
                         f"got {f.dtype} of shape {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces index outside [0, {len(v)})")
    return v, f


def _unit(x):
    """Rows of x [N, 3] scaled to unit length."""
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _bounds(v):
    lo, hi = v.min(axis=0), v.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    return lo, hi, (diag if diag > 0 else 1.0)


def _scale(v):
    """Length scale for offsets: max(bbox diagonal, max |coordinate|), so an offset also clears
    float32 rounding of coordinates far from the origin."""
    return max(_bounds(v)[2], float(np.abs(v).max()))


# ----------------------------------------------------------------------------- camera

def _camera(v, fov, eye=None, look=None):
    half = np.radians(fov) / 2
    if eye is None:
        lo, hi, diag = _bounds(v)
        centre = (lo + hi) / 2
        back = _unit(np.asarray(VIEW, np.float64)[None])[0]   # camera looks along -back
        eye = centre + back * (diag / 2) / np.sin(half)        # the bounding sphere just fits
    else:  # a camera placed by the caller (e.g. inside a closed room)
        eye = np.asarray(eye, np.float64)
        back = -_unit(np.asarray(look, np.float64)[None])[0]
    right = _unit(np.cross(np.asarray(UP, np.float64), back)[None])[0]
    up = np.cross(back, right)
    return eye, -back, right, up, np.tan(half)


def _pixel_rays(v, width, height, px, py, fov, eye=None, look=None):
    """Rays through image positions px in [0, width), py in [0, height) (py = 0 at the top)."""
    eye, forward, right, up, t = _camera(v, fov, eye, look)
    sx = (2 * px / width - 1) * t * (width / height)
    sy = (1 - 2 * py / height) * t
    d = _unit(forward[None] + sx[:, None] * right[None] + sy[:, None] * up[None])
    return np.broadcast_to(eye, d.shape).copy(), d


def camera_grid(vertices, width: int, height: int, *, fov: float = FOV_DEGREES):
    """Primary rays through the pixel centres of a ``width`` x ``height`` image.

    Args:
      vertices: [V, 3] mesh vertices (only their bounding box is used).
      width, height: image size in pixels.
      fov: vertical field of view in degrees.

    Returns:
      ``(origins, directions)``, float64 [height * width, 3]; ray ``r * width + c`` goes through
      row ``r`` (0 at the top), column ``c`` (0 at the left), so ``t.reshape(height, width)``
      is an image. Every origin is the camera position, outside the bounding box.
    """
    v = _vertices(vertices)
    width, height = _count("width", width), _count("height", height)
    if width == 0 or height == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    py, px = np.divmod(np.arange(width * height), width)
    return _pixel_rays(v, width, height, px + 0.5, py + 0.5, fov)


def camera_rays(vertices, n: int, *, seed: int = 0, fov: float = FOV_DEGREES, eye=None,
                look=None):
    """``n`` primary rays of the pinhole camera of :func:`camera_grid`, on a grid of
    ``w = ceil(sqrt(n))`` by ``h = ceil(n / w)`` pixels: ``n`` pixels evenly spread over the
    grid in row-major order, each ray through a uniformly jittered point of its pixel.
    ``eye`` and ``look`` ([3] each, both or neither) place the camera instead: at ``eye``,
    looking along ``look`` (+y up), e.g. inside a closed scene.

    Returns:
      ``(origins, directions)``, float64 [n, 3], directions of unit length.
    """
    v = _vertices(vertices)
    n = _count("n", n)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    w = int(np.ceil(np.sqrt(n)))
    h = -(-n // w)
    pixel = (np.arange(n) * (w * h)) // n
    py, px = np.divmod(pixel, w)
    if (eye is None) != (look is None):
        raise ValueError("eye and look are given together or not at all")
    jitter = np.random.default_rng(seed).random((n, 2))
    return _pixel_rays(v, w, h, px + jitter[:, 0], py + jitter[:, 1], fov, eye, look)


# ----------------------------------------------------------------------------- random

def _sphere(rng, n):
    """[n, 3] directions uniform on the unit sphere."""
    d = rng.standard_normal((n, 3))
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.where(norm > 1e-12, norm, 1.0)


def random_rays(vertices, n: int, *, seed: int, margin: float = 0.25):
    """``n`` incoherent rays: origins uniform in the bounding box grown by ``margin`` times its
    largest extent on every side (so some start inside the mesh, some outside), directions
    uniform on the unit sphere.

    Returns:
      ``(origins, directions)``, float64 [n, 3], directions of unit length.
    """
    v = _vertices(vertices)
    n = _count("n", n)
    lo, hi, diag = _bounds(v)
    pad = margin * max(float((hi - lo).max()), 1e-3 * diag)
    rng = np.random.default_rng(seed)
    origins = lo - pad + rng.random((n, 3)) * (hi - lo + 2 * pad)
    return origins, _sphere(rng, n)


# ----------------------------------------------------------------------------- surface

def _surface_points(v, f, n, rng):
    """n points uniform by area on the surface: points [n, 3], unit face normals [n, 3]."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = np.linalg.norm(cross, axis=1)
    if not area.sum() > 0:
        raise ValueError("every triangle has zero area: no surface to sample")
    tri = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random((2, n))
    s = np.sqrt(r1)
    b0, b1, b2 = 1 - s, s * (1 - r2), s * r2          # uniform barycentrics
    p = b0[:, None] * a[tri] + b1[:, None] * b[tri] + b2[:, None] * c[tri]
    return p, cross[tri] / area[tri, None]


def _basis(nrm):
    """Two unit tangents completing the unit normals nrm [n, 3] to orthonormal frames
    (Duff et al., JCGT 2017)."""
    sign = np.where(nrm[:, 2] >= 0, 1.0, -1.0)
    a = -1 / (sign + nrm[:, 2])
    b = nrm[:, 0] * nrm[:, 1] * a
    t = np.stack([1 + sign * nrm[:, 0] ** 2 * a, sign * b, -sign * nrm[:, 0]], axis=1)
    s = np.stack([b, sign + nrm[:, 1] ** 2 * a, -nrm[:, 1]], axis=1)
    return t, s


_SIDES = ("random", "front", "back")


def surface_rays(vertices, faces, n: int, *, seed: int, side: str = "random", offset: float = None):
    """``n`` diffuse secondary rays: each leaves a point uniform by area on the surface, offset
    by ``offset`` along the (unit, geometric) face normal to one side, in a cosine-weighted
    direction in the hemisphere on that side.

    Args:
      vertices, faces: [V, 3] and [F, 3] mesh.
      n: number of rays.
      seed: RNG seed.
      side: which side of each triangle the ray leaves from: ``"front"`` (the side the
        right-handed normal (b - a) x (c - a) points to), ``"back"``, or ``"random"`` (each ray
        picks one with probability 1/2, so on a closed mesh about half the rays start inside).
      offset: distance from the surface; ``None`` means ``OFFSET`` times the scene scale
        (max(bbox diagonal, max |coordinate|)).

    Returns:
      ``(origins, directions)``, float64 [n, 3], directions of unit length with
      dot(direction, offset normal) > 0.
    """
    v, f = _triangles(vertices, faces)
    n = _count("n", n)
    if side not in _SIDES:
        raise ValueError(f"side={side!r} is not one of {_SIDES}")
    offset = OFFSET * _scale(v) if offset is None else float(offset)
    rng = np.random.default_rng(seed)
    p, nrm = _surface_points(v, f, n, rng)
    flip = rng.random(n) < 0.5                        # drawn for every side: same stream
    sign = {"front": np.ones(n), "back": -np.ones(n), "random": np.where(flip, -1.0, 1.0)}[side]
    nrm = nrm * sign[:, None]
    r1, r2 = rng.random((2, n))
    r, phi = np.sqrt(r1), 2 * np.pi * r2              # Malley: disk -> cosine hemisphere
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - r1))
    t, s = _basis(nrm)
    d = _unit(x[:, None] * t + y[:, None] * s + z[:, None] * nrm)
    return p + offset * nrm, d


def light_position(vertices):
    """The default point light of :func:`shadow_rays`, float64 [3]: the bounding-box centre plus
    ``LIGHT`` times the bounding-box diagonal (outside the box, above and to the front-left)."""
    v = _vertices(vertices)
    lo, hi, diag = _bounds(v)
    return (lo + hi) / 2 + np.asarray(LIGHT, np.float64) * diag


def shadow_rays(vertices, faces, n: int, *, seed: int, light=None, offset: float = None):
    """``n`` shadow rays: from points uniform by area on the surface, offset by ``offset``
    along the face normal on the side facing the light, toward a point light.

    Args:
      vertices, faces: [V, 3] and [F, 3] mesh.
      n: number of rays.
      seed: RNG seed.
      light: [3] light position; ``None`` means :func:`light_position`.
      offset: distance from the surface; ``None`` means ``OFFSET`` times the scene scale.

    Returns:
      ``(origins, directions, tmax)``: float64 [n, 3], [n, 3] (unit length) and [n], with
      ``origins + tmax[:, None] * directions`` at the light: a point is lit iff
      ``any_hit(origins, directions, tmax=tmax)`` is false. On a closed mesh a point whose
      face looks away from the light starts just inside the solid, so its ray is blocked.
    """
    v, f = _triangles(vertices, faces)
    n = _count("n", n)
    light = light_position(v) if light is None else np.asarray(light, np.float64)
    if light.shape != (3,) or not np.all(np.isfinite(light)):
        raise ValueError(f"light must be a finite point of shape [3], got {light!r}")
    offset = OFFSET * _scale(v) if offset is None else float(offset)
    p, nrm = _surface_points(v, f, n, np.random.default_rng(seed))
    facing = np.where(np.einsum("ij,ij->i", light - p, nrm) >= 0, 1.0, -1.0)
    o = p + (offset * facing)[:, None] * nrm
    to = light - o
    tmax = np.linalg.norm(to, axis=1)
    return o, to / tmax[:, None], tmax
