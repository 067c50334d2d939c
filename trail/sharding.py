"""Rays over several devices (and hosts) with JAX's own sharding: :func:`shard_rays`.

The BVH is replicated; the rays are split along their first axis over one axis of a
:class:`jax.sharding.Mesh`; every device traces its own shard with its own persistent lanes
(:func:`jax.shard_map`: no communication at all inside the traversal, and the lane queue of
:mod:`trail.lanes` stays per device). The result is sharded like the rays. On several hosts the
same code runs on a global mesh after ``jax.distributed.initialize()`` (each host passes its
addressable part of a global array, e.g. from ``jax.make_array_from_process_local_data``).

>>> mesh = jax.make_mesh((jax.device_count(),), ("rays",))
>>> hit = trail.shard_rays(trail.closest_hit, mesh)(bvh, origins, directions, stack_size=5)
"""

from __future__ import annotations

import functools

import jax
from jax.sharding import NamedSharding, PartitionSpec as P

from . import api, buckets


def shard_rays(traversal, mesh: jax.sharding.Mesh, axis: str | None = None):
    """Wrap a traversal (``trail.closest_hit``, ``trail.any_hit``, ...; called as
    ``traversal(bvh, origins, directions, **options)``) so that the rays, [R, 3] with R a
    multiple of the mesh axis size, are traced in shards over ``axis`` of ``mesh`` (default its
    only or first axis). ``tmin``/``tmax``, when given as [R] arrays, are sharded the same way.
    The BVH is padded into its bucket (:mod:`trail.buckets`); the rays are not (R must split
    evenly over the devices, and a global array is not cut on one host), so each distinct R
    compiles once."""
    axis = mesh.axis_names[0] if axis is None else axis
    if axis not in mesh.axis_names:
        raise ValueError(f"axis={axis!r} is not one of the mesh's axes {mesh.axis_names}")
    size = mesh.shape[axis]

    def wrapped(bvh, origins, directions, *, tmin=None, tmax=None, **options):
        n = origins.shape[0] if getattr(origins, "ndim", 0) == 2 else None
        if n is None or getattr(directions, "shape", None) != origins.shape:
            raise ValueError(f"shard_rays needs origins and directions of one shape [R, 3], got "
                             f"{getattr(origins, 'shape', None)} and {getattr(directions, 'shape', None)}")
        if n % size:
            raise ValueError(f"{n} rays do not split evenly over the {size} devices of mesh axis "
                             f"{axis!r}: pad them to a multiple of {size}")
        bounds = {name: b for name, b in (("tmin", tmin), ("tmax", tmax)) if b is not None}
        per_ray = {name: b for name, b in bounds.items() if getattr(b, "ndim", 0) == 1}
        scalar = tuple(sorted((name, float(b)) for name, b in bounds.items() if name not in per_ray))
        put = functools.partial(jax.device_put, device=NamedSharding(mesh, P(axis)))
        fn = _compiled(tuple(sorted(per_ray)), scalar, tuple(sorted(options.items())))
        # the BVH in its bucket (trail.buckets): meshes of similar size share one compile
        return fn(buckets.bucket(bvh), put(origins), put(directions),
                  {k: put(v) for k, v in per_ray.items()})

    @functools.lru_cache(maxsize=None)
    def _compiled(per_ray, scalar, options):
        """One jitted shard_map per call signature, so repeated calls reuse its compile."""
        def local(bvh, o, d, per):
            return traversal(bvh, o, d, **per, **dict(scalar), **dict(options))

        rays = P(axis)
        # check_vma=False: the traversal's loop state starts device-invariant (empty stacks,
        # no hit) and becomes per-device; each shard is independent, nothing is reduced
        specs = (P(), rays, rays, {k: rays for k in per_ray})
        return api.program(jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=rays,
                                         check_vma=False))

    return wrapped
