"""Triangle meshes from files: the scenes shipped with trail, and any file trimesh reads.

>>> vertices, faces = trail.scene.load("bunny")          # an embedded scene, by short name
>>> vertices, faces = trail.scene.load("part.stl")       # any mesh file trimesh can read

``load`` returns ``vertices`` float64 [V, 3] and ``faces`` int32 [F, 3] (indices into
``vertices``), exactly as ``trimesh.load(path, force="mesh")`` gives them (its default
processing merges duplicate vertices, which is what makes an STL file indexed).

Embedded scenes (``SCENES``) live in ``trail/data`` (see its README.md for attribution and sizes):
``box``, ``bunny``, ``fandisk``, ``featuretype``, ``torus``. Larger meshes for optional long
scripts may be found with ``shared_scenes()``; nothing in the test suite depends on them.

This module does not import jax.
"""

from __future__ import annotations

import atexit
import contextlib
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
        OFF, GLB, ...), or the short name of an embedded scene (see ``SCENES``).

    Returns:
      ``(vertices, faces)``: float64 [V, 3] and int32 [F, 3], C-contiguous; every face index
      lies in [0, V).

    Raises:
      FileNotFoundError: the file does not exist.
      ValueError: trimesh cannot read the file, or it holds no triangles (a point cloud, an
        empty or corrupt file).
    """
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
