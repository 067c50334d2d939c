"""Triangle meshes from files: the scenes shipped with trail, and any file trimesh reads.

>>> vertices, faces = trail.scene.load("bunny")          # an embedded scene, by short name
>>> vertices, faces = trail.scene.load("part.stl")       # any mesh file trimesh can read

``load`` returns ``vertices`` float64 [V, 3] and ``faces`` int32 [F, 3] (indices into
``vertices``), exactly as ``trimesh.load(path, force="mesh")`` gives them (its default
processing merges duplicate vertices, which is what makes an STL file indexed).

Embedded scenes (``SCENES``) live in ``trail/data`` (see its README.md for attribution and sizes):
``box``, ``bunny``, ``fandisk``, ``featuretype``, ``torus``. Built scenes (``BUILT``) are made
from them: ``room`` (:func:`room`), 1,031,040 triangles of posed copies of bunny, fandisk,
featuretype and torus inside a closed room, the benchmark's scene of real size; ``load("room")``
gives it. Larger meshes for optional long scripts may be found with ``shared_scenes()``;
nothing in the test suite depends on them.

This module does not import jax.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import importlib.resources
import os
import pathlib
from typing import Union

import numpy as np

PathLike = Union[str, "os.PathLike[str]"]

# short name -> file name in trail/data
_FILES = {
    "box": "box.STL",
    "bunny": "bunny.ply",
    "fandisk": "fandisk.obj",
    "featuretype": "featuretype.STL",
    "torus": "torus.STL",
}
SCENES: tuple = tuple(sorted(_FILES))
"""Short names of the embedded scenes, accepted by :func:`scene_path` and :func:`load`."""

DEFAULT_SCENE = "bunny"

# Keeps extracted copies alive when the package is not on a plain file system (e.g. a zip).
_extracted = contextlib.ExitStack()
atexit.register(_extracted.close)


def _data_file(filename: str) -> pathlib.Path:
    resource = importlib.resources.files(__package__).joinpath("data", filename)
    if isinstance(resource, pathlib.Path):
        return resource
    return pathlib.Path(_extracted.enter_context(importlib.resources.as_file(resource)))


def default_scene_path() -> pathlib.Path:
    """Path of the embedded Stanford bunny (16,301 triangles, 8,146 vertices, open)."""
    return _data_file(_FILES[DEFAULT_SCENE])


def scene_path(name: PathLike) -> pathlib.Path:
    """Resolve a scene: an embedded short name (one of ``SCENES``, case-insensitive, e.g.
    ``"bunny"``, ``"torus"``) gives the embedded file; anything else is taken as a file path.

    Raises FileNotFoundError (naming the embedded scenes) when the path does not exist."""
    if isinstance(name, str) and name.lower() in _FILES:
        return _data_file(_FILES[name.lower()])
    path = pathlib.Path(os.fspath(name)).expanduser()
    if not path.is_file():
        raise FileNotFoundError(
            f"scene {os.fspath(name)!r} is neither an embedded scene {SCENES} nor an existing file"
            + (" (it is a directory)" if path.is_dir() else ""))
    return path


def load(path: PathLike):
    """Load a triangle mesh.

    Args:
      path: a file in any format ``trimesh.load(path, force="mesh")`` reads (PLY, OBJ, STL,
        OFF, GLB, ...), the short name of an embedded scene (see ``SCENES``), or of a built
        one (``BUILT``: ``"room"``, :func:`room`'s arrays, copies).

    Returns:
      ``(vertices, faces)``: float64 [V, 3] and int32 [F, 3], C-contiguous; every face index
      lies in [0, V).

    Raises:
      FileNotFoundError: the file does not exist.
      ValueError: trimesh cannot read the file, or it holds no triangles (a point cloud, an
        empty or corrupt file).
    """
    if isinstance(path, str) and path.lower() in BUILT:
        v, f = BUILT[path.lower()]()
        return v.copy(), f.copy()
    import trimesh  # deferred: importing trimesh costs ~0.3 s

    file = scene_path(path)
    try:
        mesh = trimesh.load(file, force="mesh")
    except Exception as e:  # trimesh raises many kinds (NotImplementedError, ValueError, ...)
        raise ValueError(f"trimesh could not read {str(file)!r} as a mesh: {type(e).__name__}: {e}") from e
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))))
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))))
    if faces.ndim != 2 or faces.shape[0] == 0 or faces.shape[1] != 3:
        raise ValueError(f"{str(file)!r} holds no triangles (trimesh read faces of shape "
                         f"{faces.shape} and vertices of shape {vertices.shape})")
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"{str(file)!r}: face indices outside [0, {len(vertices)})")
    return vertices, np.ascontiguousarray(faces, dtype=np.int32)


def _repo_root() -> pathlib.Path:
    return pathlib.Path(__file__).resolve().parent.parent


def shared_scenes() -> list:
    """Mesh files in the ``shared/scenes`` folder next to the repository (``../shared/scenes``
    relative to the repository root, or ``shared/scenes`` inside it), sorted by name; an empty
    list when there is no such folder. For optional long scripts only: tests must not depend on
    it."""
    root = _repo_root()
    suffixes = {".ply", ".obj", ".stl", ".off", ".glb", ".gltf", ".3mf", ".dae"}
    for folder in (root.parent / "shared" / "scenes", root / "shared" / "scenes"):
        if folder.is_dir():
            return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes),
                          key=lambda p: p.name.lower())
    return []


# ----------------------------------------------------------------------------- the room

ROOM_SIZE = (12.0, 8.0, 12.0)
"""Inner extent of :func:`room`'s box (x, y up, z), from the origin."""
ROOM_CELL = 2.0
"""Edge of the cells of :func:`room`'s grid; one posed copy per occupied cell."""
ROOM_COPIES = {"bunny": 32, "torus": 24, "fandisk": 32, "featuretype": 32}
"""How many posed copies of each embedded mesh :func:`room` places (120 in all)."""
ROOM_WALL_QUAD = 0.5
"""Edge of the squares (two triangles each) the room's six walls are cut into."""
ROOM_EYE = (6.0, 4.0, 6.0)
"""The room's camera and light stand in its empty middle: the eye at the centre ..."""
ROOM_LOOK = (0.55, -0.25, 1.0)
"""... looking along this direction (normalised when used) ..."""
ROOM_LIGHT = (6.5, 5.5, 5.5)
"""... and the point light of its shadow rays."""
ROOM_FOV_DEGREES = 70.0


def _rotation(rng) -> np.ndarray:
    """A rotation matrix drawn uniformly (QR of a Gaussian matrix, signs fixed, det +1)."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))[None, :]
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _walls(edge: float = ROOM_WALL_QUAD):
    """The room's six walls as triangles wound so that every normal points into the room."""
    size = np.asarray(ROOM_SIZE)
    verts, faces = [], []
    base = 0
    for axis in range(3):
        u, w = [a for a in range(3) if a != axis]
        nu, nw = (max(1, int(round(size[a] / edge))) for a in (u, w))
        gu, gw = np.meshgrid(np.linspace(0, size[u], nu + 1), np.linspace(0, size[w], nw + 1),
                             indexing="ij")
        idx = np.arange((nu + 1) * (nw + 1)).reshape(nu + 1, nw + 1)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
        c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        quad = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        for side in (0.0, size[axis]):
            p = np.zeros(((nu + 1) * (nw + 1), 3))
            p[:, u], p[:, w], p[:, axis] = gu.ravel(), gw.ravel(), side
            f = quad.copy()
            # (b - a) x (c - a) of (a, b, c) points along +axis when (u, w, axis) is right-handed
            inward_plus = (side == 0.0)
            right_handed = (u, w, axis) in ((0, 1, 2), (1, 2, 0), (2, 0, 1))
            if inward_plus != right_handed:
                f = f[:, ::-1]
            verts.append(p)
            faces.append(f + base)
            base += len(p)
    return np.concatenate(verts), np.concatenate(faces)


@functools.lru_cache(maxsize=4)
def _room(copies: tuple, quad: float):
    rng = np.random.default_rng(20190707)
    size = np.asarray(ROOM_SIZE)
    cells = np.stack(np.meshgrid(*(np.arange(int(s / ROOM_CELL)) for s in size), indexing="ij"),
                     -1).reshape(-1, 3)
    centre = (cells + 0.5) * ROOM_CELL
    eye = np.asarray(ROOM_EYE)
    free = np.all(np.abs(centre - eye) < ROOM_CELL, axis=1)  # the 8 cells around the eye
    cells = centre[~free][rng.permutation(int(np.sum(~free)))]
    names = [n for n, c in sorted(copies) for _ in range(c)]
    names = [names[i] for i in rng.permutation(len(names))]
    if len(names) > len(cells):
        raise ValueError(f"{len(names)} copies for {len(cells)} cells")
    meshes = {n: load(n) for n, _ in copies}
    wv, wf = _walls(quad)
    verts, faces = [wv], [wf]
    base = len(wv)
    for name, cell in zip(names, cells):
        v, f = meshes[name]
        lo, hi = v.min(0), v.max(0)
        # a bounding-box diagonal of 0.6-0.8 cells and a shift of at most 0.1 cells: each copy
        # stays inside its cell (no overlaps, nothing through a wall or near the eye or light)
        scale = rng.uniform(0.6, 0.8) * ROOM_CELL / np.linalg.norm(hi - lo)
        p = ((v - (lo + hi) / 2) * scale) @ _rotation(rng).T
        p = p + cell + rng.uniform(-0.1, 0.1, 3) * ROOM_CELL
        verts.append(p)
        faces.append(f.astype(np.int64) + base)
        base += len(p)
    v = np.ascontiguousarray(np.concatenate(verts), dtype=np.float64)
    f = np.ascontiguousarray(np.concatenate(faces), dtype=np.int32)
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


def room(copies: dict = None, *, quad: float = ROOM_WALL_QUAD):
    """The benchmark's scene of real size: 120 posed copies of the embedded meshes (32 bunnies,
    24 tori, 32 fandisks, 32 featuretypes; each uniformly scaled to a bounding-box diagonal of
    0.6-0.8 of a ``ROOM_CELL`` cell, turned by a random rotation and shifted by at most 0.1
    cells, one per cell of a 6 x 4 x 6 grid, the cells drawn at random, so no copy touches
    another or a wall) inside a closed box of ``ROOM_SIZE`` whose walls face
    inward; the 8 cells around ``ROOM_EYE`` stay empty for the camera and the light.
    1,031,040 triangles, 515,190 vertices. Deterministic (a fixed seed); built once per process
    (about 1.5 s; the arrays returned are read-only and shared).

    Every ray that starts inside the room and off the copies hits something: the
    benchmark's camera rays (from ``ROOM_EYE`` along ``ROOM_LOOK``), diffuse rays leaving the
    surfaces' front side, and shadow rays toward ``ROOM_LIGHT``.

    Args:
      copies: {embedded mesh name: number of copies}, default ``ROOM_COPIES`` (at most 136 in
        all: the grid's free cells); a smaller room for tests, the same walls and camera.
      quad: edge of the wall squares (two triangles each), default ``ROOM_WALL_QUAD``.

    Returns ``(vertices, faces)``: float64 [V, 3] and int32 [F, 3]."""
    copies = ROOM_COPIES if copies is None else copies
    for name in copies:
        if name not in _FILES:
            raise ValueError(f"copies names {name!r}, not an embedded scene {SCENES}")
    return _room(tuple(sorted((str(n), int(c)) for n, c in copies.items())), float(quad))


BUILT = {"room": room}
"""Short names of the built scenes (:func:`load` accepts them) and their builders."""
