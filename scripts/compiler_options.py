"""The public traversal compiled with different XLA options (jax.jit's ``compiler_options``, for
these programs only): rays per process CPU-second of R(k) on the bench's camera, diffuse and
shadow rays, the options' programs timed in interleaved rounds (best of ``--rounds``), the
first call's time (compile included), and whether each gives the default's bits.

    python scripts/compiler_options.py bunny --rays 131072

trail.api.COMPILER_OPTIONS is what the measurement chose; "xla defaults" is XLA's own.
"""
import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import trail
from trail import api
from properties import bench

STATIC = ("algorithm", "k", "cull", "intersector", "query", "stats", "record", "lanes")
CANDIDATES = {
    "xla defaults": {},
    "vector width 512": {"xla_cpu_prefer_vector_width": 512},
    "copy insertion, region analysis": {"xla_cpu_copy_insertion_use_region_analysis": True},
    "both (trail's choice on AVX-512)": {"xla_cpu_prefer_vector_width": 512,
                                         "xla_cpu_copy_insertion_use_region_analysis": True},
    "fusion emitters off": {"xla_cpu_use_fusion_emitters": False},
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mesh", nargs="?", default="bunny")
    ap.add_argument("--width", type=int, default=6)
    ap.add_argument("-k", type=int, default=5)
    ap.add_argument("--rays", type=int, default=131072)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--kinds", default="camera,diffuse,shadow")
    a = ap.parse_args()
    v, f = trail.load(a.mesh)
    bvh = trail.build(v, f, width=a.width)
    programs = {name: jax.jit(api._trace.__wrapped__, static_argnames=STATIC, compiler_options=o)
                for name, o in CANDIDATES.items()}
    chosen = api._trace
    print(f"{a.mesh}, width {a.width}, R({a.k}), {a.rays} rays per kind, {jax.devices()[0].device_kind}; "
          f"trail.api.COMPILER_OPTIONS = {api.COMPILER_OPTIONS}\n")
    print("| rays | options | rays/CPU-s | vs defaults | first call s | same bits |\n|---|---|---:|---:|---:|---|")
    try:
        for kind in a.kinds.split(","):
            rs = bench.make_rays(v, f, kind, a.rays)
            o, d = jnp.asarray(rs.origins, jnp.float32), jnp.asarray(rs.directions, jnp.float32)
            tm = None if rs.tmax is None else jnp.asarray(rs.tmax, jnp.float32)
            if kind == "shadow":
                call = lambda: trail.any_hit(bvh, o, d, stack_size=a.k, tmax=tm)  # noqa: E731
            else:
                call = lambda: trail.closest_hit(bvh, o, d, stack_size=a.k)  # noqa: E731
            first, bits = {}, {}
            for name, program in programs.items():
                api._trace = program
                t0 = time.process_time()
                bits[name] = np.asarray(jax.block_until_ready(call()).t).view(np.uint32)
                first[name] = time.process_time() - t0
            best = {name: np.inf for name in programs}
            for _ in range(a.rounds):
                for name, program in programs.items():
                    api._trace = program
                    t0 = time.process_time()
                    jax.block_until_ready(call())
                    best[name] = min(best[name], time.process_time() - t0)
            for name in programs:
                print(f"| {kind} | {name} | {a.rays / best[name]:,.0f} | "
                      f"{best['xla defaults'] / best[name]:.2f} | {first[name]:.1f} | "
                      f"{np.array_equal(bits[name], bits['xla defaults'])} |", flush=True)
    finally:
        api._trace = chosen


if __name__ == "__main__":
    main()
