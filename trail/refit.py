"""Refit: new boxes for moved vertices, the same tree (for deforming meshes).

>>> bvh = trail.build(vertices, faces, width=6)
>>> moved = trail.refit(bvh, new_vertices, faces)      # same topology, new triangles and boxes
>>> hit = trail.closest_hit(moved, origins, directions)

One jit-compiled JAX program per array shape (:func:`_refit`): the triangle rows are gathered
from the new vertices (rounded to the BVH's dtype, as :func:`trail.build` rounds them), every
LEAF slot's box is the union of its triangles' vertices, then the interior slots are filled
bottom-up, one level per iteration from the deepest: a slot whose child is on level L gets the
union of that child's slot boxes (EMPTY slots hold +inf/-inf, so they drop out of the union).

Conservative in the BVH's float dtype: a box is a min/max of stored vertex coordinates, and
min/max round nothing, so every box contains exactly what it bounds (the same boxes
:func:`trail.build`'s outward rounding gives for the rounded vertices). The result passes
:func:`trail.bvh.validate`, and R(k) and F on it return the brute-force hits of the moved mesh
bit for bit. The tree is not rebuilt: after large deformations its boxes overlap more and rays
take more steps (``python scripts/refit_bench.py`` measures how many).

A BVH padded into a bucket (:func:`trail.buckets.bucket`) refits as it is (padding rows stay
EMPTY, padding triangles prim -1), so refitting the bucketed BVH keeps both the refit and the
traversal compiles shared across meshes of similar size.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .build import _check_faces, _check_vertices
from .bvh import BVH, LEAF, NODE, node_levels


def refit(bvh: BVH, vertices, faces=None) -> BVH:
    """``bvh`` (from :func:`trail.build` or :func:`trail.from_topology`) with its triangles
    replaced by the moved ones and its boxes recomputed, same topology.

    ``vertices`` [V, 3] with ``faces`` [F, 3]: the mesh as given to :func:`trail.build` (triangle
    row r becomes ``vertices[faces[prim[r]]]``); or, with ``faces=None``, ``vertices`` is a
    triangle soup [F, 3, 3] indexed by primitive id (as for ``build_from_triangles``). Every
    primitive id of the BVH must be a face. Raises ValueError naming the bad argument.
    ``vertices`` may be a traced array (inside the caller's jit, or under ``jax.grad``); the
    BVH must be concrete. Differentiable in ``vertices``: the triangle rows carry their
    derivative (a gather), the boxes none (they only decide which triangle a ray finds; see
    :mod:`trail.derivatives`).
    """
    if not isinstance(bvh, BVH):
        raise TypeError(f"bvh must be a trail.BVH, got {type(bvh).__name__}")
    dtype = np.dtype(bvh.tri.dtype).type
    prim = np.asarray(bvh.prim)
    n_prims = int(prim.max(initial=-1)) + 1
    traced = isinstance(vertices, jax.core.Tracer)
    if faces is None:
        shape = tuple(np.shape(vertices))
        if len(shape) != 3 or shape[1:] != (3, 3):
            raise ValueError(f"vertices must have shape [F, 3, 3] (a triangle soup) when faces is "
                             f"None, got shape {shape}")
        n_verts = shape[0] * 3
        faces = np.arange(n_verts, dtype=np.int64).reshape(-1, 3)
        vertices = vertices.reshape(-1, 3) if traced else np.asarray(vertices).reshape(-1, 3)
    else:
        n_verts = np.shape(vertices)[0] if np.ndim(vertices) == 2 else -1
        if np.ndim(vertices) != 2 or np.shape(vertices)[1] != 3:
            raise ValueError(f"vertices must have shape [V, 3], got shape {tuple(np.shape(vertices))}")
    f = _check_faces(faces, n_verts)
    if f.shape[0] < n_prims:
        raise ValueError(f"faces has {f.shape[0]} rows but the BVH holds primitive ids up to "
                         f"{n_prims - 1}: refit needs the faces the BVH was built from")
    if traced:
        v = vertices.astype(dtype)
    else:
        v = jax.device_put(_check_vertices(vertices, dtype))
    level = _levels(bvh)
    lo, hi, tri = _refit(bvh.lo, bvh.hi, bvh.kind, bvh.index, bvh.count, bvh.prim, level, v,
                         jax.device_put(f.astype(np.int32)), max_leaf=bvh.max_leaf,
                         depth=bvh.depth)
    out = dataclasses.replace(bvh, lo=lo, hi=hi, tri=tri)
    object.__setattr__(out, "_levels", level)  # same topology: the next refit reuses it
    return out


def _levels(bvh: BVH):
    """Level of every node row (-1 for padding), on the device; computed once per BVH object
    and kept with it, and handed on to the refit result (same topology)."""
    cached = bvh.__dict__.get("_levels")
    if cached is None:
        with jax.ensure_compile_time_eval():  # a concrete array also inside the caller's jit
            cached = jax.device_put(node_levels(bvh.kind, bvh.index))
        object.__setattr__(bvh, "_levels", cached)
    return cached


@functools.partial(jax.jit, static_argnames=("max_leaf", "depth"))
def _refit(lo, hi, kind, index, count, prim, level, vertices, faces, *, max_leaf, depth):
    """New (lo, hi, tri) for the moved ``vertices`` [V, 3] (BVH dtype) and ``faces`` [F, 3]."""
    dt = lo.dtype
    used = prim >= 0
    corner = faces[jnp.where(used, prim, 0)]  # [P, 3] vertex ids
    tri = jnp.stack([vertices[corner[:, c]] for c in range(3)], axis=1)  # [P, 3, 3]
    tri = jnp.where(used[:, None, None], tri, jnp.zeros((), dt))  # padding rows stay zero
    corners = jax.lax.stop_gradient(tri)  # boxes carry no derivative (trail.derivatives)
    vlo = jnp.minimum(jnp.minimum(corners[:, 0], corners[:, 1]), corners[:, 2])  # [P, 3] (exact)
    vhi = jnp.maximum(jnp.maximum(corners[:, 0], corners[:, 1]), corners[:, 2])

    # LEAF slots: the union of their triangles (rows index ... index + count - 1)
    is_leaf = kind == LEAF
    j = jnp.arange(max_leaf, dtype=jnp.int32)
    in_leaf = is_leaf[..., None] & (j < count[..., None])  # [M, N, L]
    rows = jnp.where(in_leaf, index[..., None] + j, 0)
    leaf_lo = jnp.where(in_leaf[..., None], vlo[rows], jnp.inf).min(axis=2)
    leaf_hi = jnp.where(in_leaf[..., None], vhi[rows], -jnp.inf).max(axis=2)
    lo = jnp.where(is_leaf[..., None], leaf_lo, lo).astype(dt)
    hi = jnp.where(is_leaf[..., None], leaf_hi, hi).astype(dt)

    # interior slots, bottom-up: iteration i fills the slots whose child is on level depth-1-i
    is_node = kind == NODE
    child = jnp.where(is_node, index, 0)
    child_level = jnp.where(is_node, level[child], -1)

    def up(i, boxes):
        lo, hi = boxes
        now = (child_level == depth - 1 - i)[..., None]
        # every node's own box (a dense reduction over its slots), then one [M, N] gather
        return (jnp.where(now, lo.min(axis=1)[child], lo),
                jnp.where(now, hi.max(axis=1)[child], hi))

    lo, hi = jax.lax.fori_loop(0, depth, up, (lo, hi))
    return lo, hi, tri
