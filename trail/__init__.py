"""trail: wide-BVH ray traversal with a short stack and a restart trail, in JAX.

>>> bvh = trail.build(vertices, faces, width=6)
>>> hit = trail.closest_hit(bvh, origins, directions, stack_size=5)   # R(5)
>>> ref = trail.closest_hit_full_stack(bvh, origins, directions)      # F
"""

from . import cache as _cache
_cache.enable()  # JAX's persistent compilation cache (trail.cache: where, and how to turn it off)

from .api import (Hit, all_hits, any_hit, closest_hit, closest_hit_brute_force,
                  closest_hit_full_stack)
from .bvh import BVH, InvalidBVH, from_arrays, max_depth, validate
from .compressed import CompressedBVH, compress
from .refit import refit
from .sharding import shard_rays
from .visit import Record, Stats

try:  # builders and scene loading (modules added alongside)
    from .build import build
    from .topology import from_topology, to_topology
except ImportError:  # pragma: no cover
    pass
try:
    from .scene import load
except ImportError:  # pragma: no cover
    pass

__all__ = ["BVH", "CompressedBVH", "Hit", "compress", "InvalidBVH", "Record", "Stats", "all_hits", "any_hit", "build",
           "closest_hit", "closest_hit_brute_force", "closest_hit_full_stack", "from_arrays", "shard_rays",
           "from_topology", "load", "max_depth", "refit", "to_topology", "validate"]
