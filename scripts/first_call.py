#!/usr/bin/env python
"""The first call's time (trace, compile, run) of R(5) and F in a fresh process: what a user waits
for before the first rays come back. bunny, width 6, 2^18 camera rays of the bench.

    taskset -c 1 python scripts/first_call.py                       # this tree, as the cache is now
    taskset -c 1 python scripts/first_call.py --cold-warm           # fresh processes: the cache off,
                                                                    # cold (an empty folder), warm
    mkdir -p out/before && git archive <commit> | tar -x -C out/before
    PYTHONPATH=out/before taskset -c 1 python scripts/first_call.py  # another tree, for comparison

Each call's time is split as JAX reports it: tracing the Python into a program (paid in every
process), lowering it, and compiling it (XLA) or loading it from JAX's persistent compilation
cache (trail.cache; docs/building.md). Run each tree more than once, alternating: a single run on
a shared machine says little.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

PHASES = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile or load",
          "/jax/compilation_cache/cache_retrieval_time_sec": "cache read"}


def one(a) -> dict:
    """The first calls in this process: wall and CPU seconds of each, and JAX's phases."""
    t0 = time.perf_counter()
    import numpy as np
    from jax._src import monitoring  # JAX's own timing of its compile phases

    import trail
    from properties import bench
    from trail import cache

    phases, hits = {}, [0]

    def duration(event, secs, **_):
        if event in PHASES:
            phases[PHASES[event]] = phases.get(PHASES[event], 0.0) + secs

    def count(event, **_):
        hits[0] += event == "/jax/compilation_cache/cache_hits"

    monitoring.register_event_duration_secs_listener(duration)
    monitoring.register_event_listener(count)
    imported = time.perf_counter() - t0
    v, f = trail.load(a.mesh)
    bvh = trail.build(v, f, width=a.width)
    rs = bench.make_rays(v, f, "camera", a.rays, seed=0)
    o, d = rs.origins.astype(np.float32), rs.directions.astype(np.float32)
    calls = {"R(5)": lambda: trail.closest_hit(bvh, o, d, stack_size=5),
             "F": lambda: trail.closest_hit_full_stack(bvh, o, d)}
    out = {"trail": trail.__file__, "cache": cache.folder(), "import_s": imported, "calls": {}}
    for name, call in calls.items():
        phases.clear()
        hits[0] = 0
        wall, cpu = time.perf_counter(), time.process_time()
        call().t.block_until_ready()
        out["calls"][name] = {"wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu,
                              "cache_hits": hits[0], **{k: round(s, 3) for k, s in phases.items()}}
    return out


def show(label, r):
    print(f"{label}: trail from {r['trail']}, cache {r['cache']}, import {r['import_s']:.2f} s")
    for name, c in r["calls"].items():
        split = ", ".join(f"{k} {c[k]:.2f}" for k in ("trace", "lower", "compile or load", "cache read") if k in c)
        print(f"  {name}: first call {c['wall_s']:.2f} s wall, {c['cpu_s']:.2f} CPU-s "
              f"({split}; {c['cache_hits']} cache hits)", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mesh", nargs="?", default="bunny")
    ap.add_argument("--rays", type=int, default=1 << 18)
    ap.add_argument("--width", type=int, default=6)
    ap.add_argument("--cold-warm", action="store_true",
                    help="three fresh processes: the cache off, cold (an empty folder), warm (the same folder)")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)  # a child's answer
    a = ap.parse_args(argv)
    if a.json:
        print(json.dumps(one(a)))
        return
    if not a.cold_warm:
        show("this process", one(a))
        return
    child = [sys.executable, __file__, a.mesh, "--rays", str(a.rays), "--width", str(a.width), "--json"]
    root = pathlib.Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [os.environ.get("PYTHONPATH"), str(root)]))}
    with tempfile.TemporaryDirectory() as folder:
        for label, extra in (("cache off", {"TRAIL_COMPILATION_CACHE": "0"}),
                             ("cold cache", {"TRAIL_COMPILATION_CACHE_DIR": folder}),
                             ("warm cache", {"TRAIL_COMPILATION_CACHE_DIR": folder})):
            r = subprocess.run(child, env={**env, **extra}, capture_output=True, text=True, check=True)
            show(label, json.loads(r.stdout.strip().splitlines()[-1]))


if __name__ == "__main__":
    main()
