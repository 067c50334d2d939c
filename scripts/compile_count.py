"""How many programs a workload over many meshes compiles, and what the persistent compilation
cache carries to the next process.

    python scripts/compile_count.py                              # 40 meshes, R(5) and F
    python scripts/compile_count.py --cache out/jax-cache      # run twice: the 2nd loads them

The workload: ``--meshes`` cuts of an icosphere (the first n faces, n spread over
``--min``...``--max`` triangles, all distinct), built at ``--width``, 64 rays each with R(5)
and F. Printed: the distinct bucket shapes (trail.buckets), the XLA programs compiled, the
persistent-cache hits, the growth of /proc/self/maps, and the wall time of the traces.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
import trimesh

import trail
from properties.compiles import counting_compiles, map_count
from trail import buckets


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=int, default=40)
    ap.add_argument("--min", type=int, default=300)
    ap.add_argument("--max", type=int, default=1260)
    ap.add_argument("--width", type=int, default=4)
    ap.add_argument("--cache", default=None, help="jax_compilation_cache_dir")
    args = ap.parse_args(argv)
    if args.cache:
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    m = trimesh.creation.icosphere(subdivisions=3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    sizes = np.unique(np.linspace(args.min, min(args.max, len(f)), args.meshes).astype(int))
    bvhs = [trail.build(v, f[:n], width=args.width) for n in sizes]
    shapes = {tuple(sorted(buckets.shape_of(b).items())) for b in bvhs}
    rng = np.random.default_rng(0)
    o = np.tile(np.array([[0.05, 0.1, -3.0]], np.float32), (64, 1))
    d = (rng.normal(0, 0.15, (64, 3)) + [0, 0, 1]).astype(np.float32)
    maps0 = map_count()
    t0 = time.perf_counter()
    with counting_compiles() as log:
        for b in bvhs:
            jax.block_until_ready(trail.closest_hit(b, o, d, stack_size=5).t)
            jax.block_until_ready(trail.closest_hit_full_stack(b, o, d).t)
    dt = time.perf_counter() - t0
    names = sorted(set(log.compiled))
    print(f"{len(bvhs)} meshes ({sizes[0]}...{sizes[-1]} triangles, width {args.width}), R(5) and F: "
          f"{len(shapes)} bucket shapes, {len(log.compiled)} programs compiled ({', '.join(names)}), "
          f"{log.cache_hits} of them loaded from the persistent cache, /proc/self/maps +{map_count() - maps0}, "
          f"{dt:.1f} s for all traces (compiles included)")


if __name__ == "__main__":
    main()
