#!/usr/bin/env python
"""The first call's time (trace, compile, run) of R(5) and F in a fresh process: what a user waits
for before the first rays come back. bunny, width 6, 2^18 camera rays of the bench.

    taskset -c 1 python scripts/first_call.py                       # this tree
    mkdir -p out/before && git archive <commit> | tar -x -C out/before
    PYTHONPATH=out/before taskset -c 1 python scripts/first_call.py  # another tree, for comparison

Run each tree more than once, alternating: a single run on a shared machine says little.
"""
import argparse
import time

import numpy as np

import trail
from properties import bench


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mesh", nargs="?", default="bunny")
    ap.add_argument("--rays", type=int, default=1 << 18)
    ap.add_argument("--width", type=int, default=6)
    a = ap.parse_args(argv)
    v, f = trail.load(a.mesh)
    bvh = trail.build(v, f, width=a.width)
    rs = bench.make_rays(v, f, "camera", a.rays, seed=0)
    o, d = rs.origins.astype(np.float32), rs.directions.astype(np.float32)
    calls = {"R(5)": lambda: trail.closest_hit(bvh, o, d, stack_size=5),
             "F": lambda: trail.closest_hit_full_stack(bvh, o, d)}
    print(f"trail from {trail.__file__}")
    for name, call in calls.items():
        wall, cpu = time.perf_counter(), time.process_time()
        call().t.block_until_ready()
        print(f"{name}: first call {time.perf_counter() - wall:.2f} s wall, "
              f"{time.process_time() - cpu:.2f} CPU-s", flush=True)


if __name__ == "__main__":
    main()
