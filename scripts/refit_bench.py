"""Refit against a full build: time, and what a refit tree costs in steps after deformations.

    python scripts/refit_bench.py                     # 100k and 1M triangles, width 6
    python scripts/refit_bench.py --sizes 100000 --width 8 --rays 2048
    python scripts/refit_bench.py --no-steps           # the times only

Meshes: bunny.ply subdivided until it has at least the requested size, cut to exactly that
many faces. Times (one run, same process, after a first small build that loads the build's
compiled loops): ``trail.build`` (default path, validated),
``trail.refit`` (compiled once first; best of 3; compile time printed apart). Then, for a
mild and a large deformation (a twist about the vertical axis plus per-vertex noise), the mean
steps per ray of F and R(5) on camera and diffuse rays of the deformed mesh: the refit tree
against a tree built from scratch for the deformed mesh, and the overhead refit/rebuilt - 1.
Every refit result is checked: the same closest hits (prim) as on the rebuilt tree.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
import trimesh

import trail
from properties.bench import make_rays

DEFORMATIONS = {"mild": (0.1, 0.002), "large": (1.0, 0.02)}  # (twist in half-turns, noise)


def mesh_of_size(n):
    v, f = trail.load("bunny")
    while f.shape[0] < n:
        v, f = trimesh.remesh.subdivide(v, f)
    f = f[:n]
    used = np.unique(f)
    remap = np.full(v.shape[0], -1, np.int64)
    remap[used] = np.arange(used.size)
    return v[used], remap[f]


def deform(v, twist, noise, seed=0):
    lo, hi = v.min(0), v.max(0)
    c = 0.5 * (lo + hi)
    size = float((hi - lo).max())
    a = np.pi * twist * (v[:, 1] - c[1]) / size
    x, z = v[:, 0] - c[0], v[:, 2] - c[2]
    out = v.copy()
    out[:, 0] = c[0] + np.cos(a) * x - np.sin(a) * z
    out[:, 2] = c[2] + np.sin(a) * x + np.cos(a) * z
    return out + np.random.default_rng(seed).normal(0, noise * size, v.shape)


def timed(fn, repeats=1):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out.lo)
        best = min(best, time.perf_counter() - t0)
    return best, out


def mean_steps(bvh, o, d, k):
    fn = trail.closest_hit_full_stack if k is None else trail.closest_hit
    kw = {} if k is None else dict(stack_size=k)
    h = fn(bvh, o, d, stats=True, **kw)
    return float(np.asarray(h.stats.steps).mean()), np.asarray(h.prim)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--width", type=int, default=6)
    ap.add_argument("--rays", type=int, default=4096)
    ap.add_argument("--no-steps", action="store_true", help="times only")
    args = ap.parse_args(argv)
    box = trimesh.creation.box()
    trail.build(np.asarray(box.vertices), np.asarray(box.faces), width=args.width)  # numba's loops
    for n in args.sizes:
        v, f = mesh_of_size(n)
        t_build, bvh = timed(lambda: trail.build(v, f, width=args.width))
        t_build_nocheck, _ = timed(lambda: trail.build(v, f, width=args.width, check=False))
        moved = deform(v, *DEFORMATIONS["large"])
        t0 = time.perf_counter()
        jax.block_until_ready(trail.refit(bvh, moved, f).lo)
        t_first = time.perf_counter() - t0
        t_refit, _ = timed(lambda: trail.refit(bvh, moved, f), repeats=3)
        print(f"{n} triangles, width {args.width}: build {t_build:.2f} s ({t_build_nocheck:.2f} s "
              f"without validate), refit {t_refit * 1e3:.1f} ms (first call {t_first:.2f} s, "
              f"compile included): refit/build = {t_refit / t_build:.4f}", flush=True)
        for name, (twist, noise) in ({} if args.no_steps else DEFORMATIONS).items():
            moved = deform(v, twist, noise)
            refit = trail.refit(bvh, moved, f)
            trail.validate(refit)
            rebuilt = trail.build(moved, f, width=args.width)
            for kind in ("camera", "diffuse"):
                rs = make_rays(moved, f, kind, args.rays, seed=1)
                o, d = rs.origins.astype(np.float32), rs.directions.astype(np.float32)
                cols = []
                for label, k in (("F", None), ("R(5)", 5)):
                    s_new, p_new = mean_steps(rebuilt, o, d, k)
                    s_ref, p_ref = mean_steps(refit, o, d, k)
                    assert np.array_equal(p_new, p_ref), "refit and rebuilt trees disagree on a hit"
                    cols.append(f"{label} {s_ref:.1f} vs {s_new:.1f} ({s_ref / s_new - 1:+.1%})")
                print(f"  {name:5s} deformation (twist {twist} half-turns, noise {noise}), {kind:7s} "
                      f"rays, mean steps refit vs rebuilt: " + ", ".join(cols), flush=True)


if __name__ == "__main__":
    main()
