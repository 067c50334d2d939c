"""Where a build's time goes: ``trail.build``'s phases one by one (``check=False``), then
``validate``, on one core, after one small build that loads (or compiles) the compiled loops.

    python scripts/build_phases.py                               # bunny subdivided 3 times, width 8
    python scripts/build_phases.py trail/data/torus.STL 2 6 
    python scripts/build_phases.py sphere 8 8                    # trimesh icosphere(8): 1.3M triangles

Arguments: a mesh file (or ``sphere``), how many times to subdivide it (for ``sphere``: the
icosphere's subdivisions), the width. Each phase is timed ``--repeats`` times (best). Phases:
inputs (the argument checks, the triangle gather with its boxes, the range check),
``binary_sah``, ``collapse``, arrays (outward rounding, the leaf-order gather, the BVH), then
``validate`` (and, for comparison, its numpy checks alone: ``validate(bvh, compiled=False)``);
the last line is the whole ``trail.build`` (validation included) and its
triangles per second.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # this checkout's trail

from trail import build_kernels  # noqa: E402
from trail.bvh import from_arrays, validate  # noqa: E402
from trail.scene import shared_scenes  # noqa: E402

tb = importlib.import_module("trail.build")  # the module (trail.build is also the function)


def mesh(name: str, subdivisions: int):
    import trimesh

    if name == "sphere":
        m = trimesh.creation.icosphere(subdivisions=subdivisions)
        return np.asarray(m.vertices), np.asarray(m.faces)
    m = trimesh.load(name, force="mesh")
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    for _ in range(subdivisions):
        v, f = trimesh.remesh.subdivide(v, f)
    return v, f


def phases(v, f, width):
    """Seconds of each phase of one build (as trail.build runs them, check=False), then
    validate."""
    clock = [time.perf_counter()]

    def lap():
        clock.append(time.perf_counter())
        return clock[-1] - clock[-2]

    out = {}
    vv, ff = tb._check_vertices(v, np.float32), tb._check_faces(f, v.shape[0])
    tri, lo, hi = build_kernels.triangles(vv, ff)
    tb._check_range(lo, hi, np.float32)
    out["inputs"] = lap()
    binary = tb.binary_sah(lo, hi)
    out["binary_sah"] = lap()
    wide = tb.collapse(binary, width)
    out["collapse"] = lap()
    blo, bhi = tb.round_outward(wide.lo, wide.hi, np.float32)
    bvh = from_arrays(blo, bhi, wide.kind, wide.index, wide.count,
                      np.take(tri, binary.perm, axis=0), binary.perm, width=width, check=False)
    out["arrays"] = lap()
    bvh.validate()
    out["validate"] = lap()
    validate(bvh, compiled=False)
    out["validate_numpy"] = lap()
    return out, binary, bvh


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = next((str(p) for p in shared_scenes() if p.name == "bunny.ply"), "sphere")
    ap.add_argument("mesh", nargs="?", default=default)
    ap.add_argument("subdivisions", nargs="?", type=int, default=3)
    ap.add_argument("width", nargs="?", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    v, f = mesh(args.mesh, args.subdivisions)
    t = time.perf_counter()
    tb.build(v, f[:8], args.width)  # the compiled loops: loaded from numba's cache, or compiled
    print(f"first build (loads the compiled loops): {time.perf_counter() - t:.2f} s")
    best, whole = {}, np.inf
    for _ in range(args.repeats):
        times, binary, bvh = phases(v, f, args.width)
        best = {k: min(best.get(k, np.inf), x) for k, x in times.items()}
        t = time.perf_counter()
        tb.build(v, f, args.width)
        whole = min(whole, time.perf_counter() - t)
    build_s = sum(x for k, x in best.items() if not k.startswith("validate"))

    def ms(x):
        return f"{x * 1e3:.1f} ms"

    print(f"{f.shape[0]} triangles, width {args.width}, best of {args.repeats}: build {ms(build_s)} "
          f"(inputs {ms(best['inputs'])}, binary_sah {ms(best['binary_sah'])}: {binary.num_nodes} "
          f"nodes in {binary.levels} levels, collapse {ms(best['collapse'])}: {bvh.num_nodes} "
          f"nodes, depth {bvh.depth}, arrays {ms(best['arrays'])}); validate {ms(best['validate'])} "
          f"(the numpy checks alone, compiled=False: {ms(best['validate_numpy'])})")
    print(f"trail.build (validation included): {ms(whole)}, {f.shape[0] / whole / 1e6:.2f}M triangles/s")


if __name__ == "__main__":
    main()
