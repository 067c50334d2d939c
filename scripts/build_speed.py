"""Build speed: triangles per second of ``trail.build`` (the default path: binned SAH, collapse,
float32 rounding, validation) against Embree's build of the same triangles (embreex: scene
commit, through its Python API, Python overhead included), in the same run, on one core.

    python scripts/build_speed.py                         # shared scenes + icosphere(8), widths 2 4 8
    python scripts/build_speed.py --meshes bunny.ply --widths 6 --no-sphere
    python scripts/build_speed.py --methods sah ploc morton --widths 8 --quality   # builders side by side
    python scripts/build_speed.py --meshes room --widths 6 --no-sphere --methods sah   # 1M triangles

``--meshes`` takes files of the shared scenes' folder, embedded scene names (bunny, ...) and
built ones (room: :func:`trail.scene.room`, 1,031,040 triangles).

``sah-numpy`` (a default row): the default build with the numpy level loops it had before the
compiled ones (``trail.build(..., compiled=False)``), which must give the same BVH (the run
stops otherwise).
The first line: the seconds of this process's first build, which loads numba's cached loops
(or compiles them, about 7 s, when the cache beside trail/build_kernels.py is empty).

``--methods``: one row per builder (``trail.build(..., method=...)``), each against the same
Embree time. ``--quality``: for each builder, the binary tree's SAH cost
(:func:`trail.build.sah_cost`) and the mean steps per ray of F and R(5) on ``--rays`` camera and
diffuse rays (:func:`properties.bench.make_rays`) on the BVH of the first width.

The process pins itself to one CPU core first (``os.sched_setaffinity``), so Embree's worker
threads, created at its first build, run on that core too. Each build is timed ``--repeats``
times (best); meshes over 200k triangles once. Below each mesh: the bytes per triangle of the
built BVH (node and triangle arrays, unpadded) for each width. ``--embree-memory``: Embree's
resident-memory growth per triangle instead (``python scripts/build_speed.py --embree-memory``).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # this checkout's trail

from trail.scene import shared_scenes  # noqa: E402

# the meshes of a shared/scenes folder beside the checkout when there is one (the two large
# ones, counter and cycloidal, are only there), else the five embedded in trail/data
SCENES = shared_scenes()[0].parent if shared_scenes() else pathlib.Path(__file__).resolve().parents[1] / "trail" / "data"


def embree_build_s(v, f) -> float:
    from embreex import mesh_construction, rtcore_scene

    v32 = np.ascontiguousarray(v, np.float32)
    f32 = np.ascontiguousarray(f, np.int32)
    o = np.zeros((1, 3), np.float32)
    d = np.ones((1, 3), np.float32)
    t0 = time.perf_counter()
    scene = rtcore_scene.EmbreeScene()
    mesh = mesh_construction.TriangleMesh(scene, v32, f32)
    scene.run(o, d)  # the scene is committed (built) on its first query
    dt = time.perf_counter() - t0
    del mesh, scene
    return dt


def rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def embree_memory(v, f) -> float:
    """Growth of this process's resident memory while Embree builds (and holds) the scene, per
    triangle: a measurement from outside (embreex exposes no memory statistics), including
    Embree's BVH, its triangle blocks and the allocator's slack (embreex passes the vertex and
    index arrays in; whether Embree copies them is not visible from here)."""
    from embreex import mesh_construction, rtcore_scene

    v32 = np.ascontiguousarray(v, np.float32)
    f32 = np.ascontiguousarray(f, np.int32)
    before = rss_bytes()
    scene = rtcore_scene.EmbreeScene()
    mesh = mesh_construction.TriangleMesh(scene, v32, f32)
    scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
    grown = rss_bytes() - before
    del mesh, scene
    return grown / f.shape[0]


def trail_build_s(v, f, width, **kw):
    import trail

    t0 = time.perf_counter()
    bvh = trail.build(v, f, width=width, **kw)
    return time.perf_counter() - t0, bvh


def first_build_s() -> float:
    """Seconds of this process's first build (8 triangles): loading the compiled build loops
    from numba's cache beside trail/build_kernels.py, or compiling them when it is empty."""
    import trimesh

    m = trimesh.creation.box()
    return trail_build_s(np.asarray(m.vertices), np.asarray(m.faces), 4)[0]


def quality(v, f, bvh, method, n_rays, name=None):
    """(SAH cost of the binary tree, {ray kind: (mean steps of F, mean steps of R(5))})."""
    import importlib

    import trail
    from properties.bench import make_rays

    tb = importlib.import_module("trail.build")
    tri = v.astype(np.float32)[f]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    binary = {"sah": lambda: tb.binary_sah(lo.astype(np.float64), hi.astype(np.float64)),
              "morton": lambda: tb.binary_morton(lo, hi),
              "ploc": lambda: tb.binary_ploc(lo, hi)}[method]()
    steps = {}
    for kind in ("camera", "diffuse"):
        r = make_rays(v, f, kind, n_rays, seed=0, scene=name)
        full = trail.closest_hit_full_stack(bvh, r.origins, r.directions, stats=True)
        short = trail.closest_hit(bvh, r.origins, r.directions, stack_size=5, stats=True)
        steps[kind] = tuple(float(np.asarray(h.stats.steps).mean()) for h in (full, short))
    return tb.sah_cost(binary), steps


def bytes_per_triangle(bvh) -> float:
    """Bytes of the built BVH's arrays (node rows: lo, hi, kind, index, count; triangle rows:
    tri, prim) per input triangle, unpadded."""
    return sum(np.asarray(x).nbytes for x in bvh.to_numpy().values()) / bvh.num_triangles


def meshes(names, sphere):
    import trimesh

    from trail import scene

    for name in names:
        known = name.lower() in scene.BUILT or name.lower() in scene.SCENES
        v, f = scene.load(name if known else str(SCENES / name))
        yield name, v, f
    if sphere:
        m = trimesh.creation.icosphere(subdivisions=8)
        yield "icosphere(8)", np.asarray(m.vertices), np.asarray(m.faces)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="*", default=sorted(p.name for p in SCENES.iterdir()
                                                          if p.suffix.lower() in (".ply", ".stl", ".obj")))
    ap.add_argument("--widths", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--no-sphere", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--all-cores", action="store_true", help="do not pin to one core")
    ap.add_argument("--methods", nargs="+", default=["sah", "sah-numpy"],
                    choices=["sah", "sah-numpy", "morton", "ploc"],
                    help="sah-numpy: the default build with its numpy loops, the same BVH")
    ap.add_argument("--quality", action="store_true",
                    help="SAH cost and mean steps of F and R(5) per builder (first width)")
    ap.add_argument("--rays", type=int, default=4096, help="rays per kind for --quality")
    ap.add_argument("--embree-memory", action="store_true",
                    help="only Embree's resident-memory growth per triangle, per mesh (a fresh process "
                         "is best: run it alone)")
    args = ap.parse_args(argv)
    if args.embree_memory:
        for name, v, f in meshes(args.meshes, not args.no_sphere):
            print(f"{name:22s} {f.shape[0]:10d} triangles: Embree resident memory +{embree_memory(v, f):.1f} "
                  f"bytes per triangle", flush=True)
        return
    if not args.all_cores:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    print(f"cores: {sorted(os.sched_getaffinity(0))}; load average {os.getloadavg()[0]:.1f}")
    print(f"first build in this process (numba's cached loops loaded, or compiled): "
          f"{first_build_s():.2f} s")
    print(f"{'mesh':22s} {'triangles':>10s} {'method':>9s} {'embree':>12s} " +
          " ".join(f"{'trail w' + str(w):>12s}" for w in args.widths) + "   (triangles/s; trail/embree)")
    import trail

    for name, v, f in meshes(args.meshes, not args.no_sphere):
        n = f.shape[0]
        reps = args.repeats if n <= 200_000 else 1
        emb = min(embree_build_s(v, f) for _ in range(reps))
        for method in args.methods:
            cols, mem, first = [], [], None
            for w in args.widths:
                if method == "sah-numpy":  # the default with its numpy loops: the same BVH
                    runs = [trail_build_s(v, f, w, compiled=False) for _ in range(reps)]
                    same = all(np.array_equal(a, b) for a, b in zip(
                        runs[0][1].to_numpy().values(), trail.build(v, f, w).to_numpy().values()))
                    if not same:
                        raise SystemExit(f"{name} w{w}: the numpy loops gave another BVH")
                else:
                    runs = [trail_build_s(v, f, w, method=method) for _ in range(reps)]
                t = min(r[0] for r in runs)
                cols.append(f"{n / t:12.0f}")
                cols.append(f"({emb / t:.3f})")
                mem.append(f"w{w} {bytes_per_triangle(runs[0][1]):.1f}")
                first = first or runs[0][1]
            print(f"{name:22s} {n:10d} {method:>9s} {n / emb:12.0f} " + " ".join(cols), flush=True)
            print(f"{'':22s} bytes per triangle (nodes + triangles): " + ", ".join(mem), flush=True)
            if args.quality and method != "sah-numpy":  # (the same trees as "sah")
                cost, steps = quality(v, f, first, method, args.rays, name)
                print(f"{'':22s} SAH cost {cost:.2f}; mean steps F / R(5), w{args.widths[0]}: " +
                      ", ".join(f"{k} {a:.1f} / {b:.1f}" for k, (a, b) in steps.items()), flush=True)


if __name__ == "__main__":
    main()
