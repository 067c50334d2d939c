"""Numerical-stability figures on hard cases, in the manner of Embree's own verifier (issue 5).

    python scripts/stability.py --quick                 # minutes
    python scripts/stability.py                         # 1M rays per configuration
    python scripts/stability.py --rays 300000 --out out/stability-300k.json

For each closed mesh (torus, fandisk, box) in each placement (identity, every coordinate + 1e5,
scaled by 1e-6, scaled by 1e6; vertices rounded to float32, which is what the BVH stores and
Embree is given), ``--rays`` rays start inside the mesh (winding number 1, at least 1e-3 of the
bounding-box diagonal from the surface; origins drawn from a pool of ``--pool`` such points): a
third in uniform random directions, a third aimed at a vertex (the aim exact in float32 where
possible: origin + direction == vertex), a third aimed at the midpoint of an edge shared by two
faces. Every such ray must hit. Methods:

- ``trail-watertight``: :func:`trail.closest_hit` (R(k), k = ``--stack-size``), the watertight test;
- ``trail-fast``: the same with ``intersector="moller-trumbore"``;
- ``embree``: Embree 4 through embreex, ``RTC_SCENE_FLAG_ROBUST`` (:class:`properties.oracle.Embree`).

Figures per method, overall and per ray kind (random / vertex / edge):

- **misses** (per million): no hit at all, although the ray starts inside (Embree's
  ``WatertightTest`` counts exactly this, and fails above 20 per million);
- **double hits** (per million, trail only): a ray with closest hit t0 on which at least two
  distinct triangles report a hit with t in [t0, fl(t0 (1 + 2^-16))] (``trail.all_hits`` on that
  interval), and those hits cross the surface more often in one direction than in the other
  by two or more (entering minus leaving, the sign of n . d; the triangles are found in the
  leaves all_hits visits on the interval): a crossing counted twice, the ray through a shared
  edge or vertex accepted by both (all) sides. Also reported with the interval [t0, t0]
  (bitwise-equal t: ``double_exact``). The other rays with two or more hits in the interval
  are **touches** (``touch``: per million): the ray crosses the surface several times at one
  point, leaving and entering again at a concave vertex or edge (net 0 or 1), or meets several
  sheets there (a quantised mesh's); a test that counts every crossing once reports them too;
- **parity errors** (per million, trail only, on the first ``--parity-rays`` rays): the number of
  hits on the whole ray (``trail.all_hits`` on [0, inf)) is even, although a ray from a point of
  winding number 1 crosses the closed surface an odd number of times (a miss or a double count);
- against a **float64 ground truth** (trail's watertight traversal with x64, on a float64 BVH of
  the same float32 vertices, the same rays; run in a subprocess, x64 being process-wide): the
  **wrong-primitive** rate (another primitive than float64's, and not a **tie**: a tie is a
  primitive that float64 also hits within 2^-16 relative of its t, or whose triangle passes within
  8 float32 ulps (of the largest coordinate of origin and hit point) of float64's hit point: an
  edge/vertex ambiguity at float32 resolution; a **graze** is a difference where the ray's line
  passes within 8 ulps of an edge of float64's or of the method's triangle, so that float32
  cannot decide it: typically a silhouette vertex or edge touched, or a triangle crossed at a
  grazing angle; **wrong** is every other difference), and the **t error in float32 ulps**
  (|t - t64| / ulp(t64)) where the primitive agrees: median, 99th, 99.9th percentile, max.

NaN / inf rays (:func:`properties.hard_cases.invalid_rays`: NaN/inf in every component, zero
directions, NaN or empty intervals), ``--invalid-rays`` per mesh at the identity placement,
against as many valid rays through the bounding box: misses (must be all), steps (must be 0 for
an invalid ray), and the time per ray relative to the valid rays (Embree's ``NaNTest`` and
``InfTest`` fail above 2.5x).

Rays go to the traversals in batches of ``--batch`` (default 4096: a vmapped while loop runs as
long as its slowest ray, so smaller batches are faster per ray on a CPU). The JSON (``--out``,
default out/stability.json) holds every count and timing; the table is printed and written next
to it (.txt).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from properties import hard_cases as hc  # noqa: E402  (numpy only: safe before choosing x64)

MESHES = ("torus", "fandisk", "box")
PLACEMENTS = tuple(hc.TRANSFORMS)
KIND_NAMES = ("random", "vertex", "edge")
DIRECTION_KINDS = tuple("dir-" + c for c in hc.DIRECTION_CLASSES)  # --directions (issue 28)
WINDOW = 2.0 ** -16  # "same t": relative window for double hits and float64 ties


# --------------------------------------------------------------------------------- helpers

def per_million(count, total):
    return 1e6 * count / total if total else 0.0


def batched(fn, arrays, batch, fill):
    """Apply fn to consecutive batches of ``batch`` rows of every array (the last one padded with
    ``fill`` rows, one per array), concatenating the numpy outputs (a tuple of arrays)."""
    n = len(arrays[0])
    outs = []
    for s in range(0, n, batch):
        part = [a[s:s + batch] for a in arrays]
        m = len(part[0])
        if m < batch:
            part = [np.concatenate([p, np.broadcast_to(f, (batch - m,) + p.shape[1:])])
                    for p, f in zip(part, fill)]
        out = fn(*part)
        outs.append([np.asarray(x)[:m] for x in out])
    return tuple(np.concatenate([o[i] for o in outs]) for i in range(len(outs[0])))


def percentiles(x):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if not x.size:
        return dict(n=0)
    q = np.percentile(x, [50, 99, 99.9])
    return dict(n=int(x.size), median=float(q[0]), p99=float(q[1]), p999=float(q[2]),
                max=float(x.max()))


def ulp32(x):
    x = np.abs(np.asarray(x, np.float64)).astype(np.float32)
    return np.spacing(x).astype(np.float64)


# --------------------------------------------------------------------------------- float32 stage

LEAVES = 32  # leaves recorded per ray for the double-hit check (a window of 2^-16 t meets few)
OVERFLOW = 1 << 20  # net_crossings' answer where more leaves were visited than recorded


def net_crossings(bvh, o, d, lo, hi, isect, batch, stack_size):
    """For each ray: the triangles trail's ``isect`` test hits with t in [lo, hi] (every one of
    them lies in a leaf that ``trail.all_hits`` visits on that interval, whose rows are tested
    here again; rays with hi < lo are skipped), entering minus leaving (the sign of n . d, n the
    float64 normal of the float32 vertices): int [n], and the same for the hits with t == lo.
    Where the record of visited leaves overflowed (more than LEAVES), OVERFLOW and 0: counted
    as a double hit, unclassified."""
    import jax
    import jax.numpy as jnp
    import trail
    from trail import intersect

    tri = np.asarray(bvh.tri, np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    rows = np.concatenate([tri, np.zeros((1, 3, 3))]).astype(np.float32)  # row -1: never hit
    step = np.arange(bvh.max_leaf)

    @jax.jit
    @jax.vmap
    def t_of(oo, dd, t0, t1, cand):
        ray = intersect.make_ray(oo, dd, t0, t1)
        return intersect.triangles(ray, cand, isect)[0]

    net_w = np.zeros(len(o), np.int64)
    net_e = np.zeros(len(o), np.int64)
    todo = np.flatnonzero(hi >= lo)
    for s in range(0, len(todo), batch):
        i = todo[s:s + batch]
        pad = np.concatenate([i, np.full(batch - len(i), i[0])])
        rec = trail.all_hits(bvh, o[pad], d[pad], tmin=lo[pad], tmax=hi[pad], stack_size=stack_size,
                             intersector=isect, record=LEAVES).record
        first, n = np.asarray(rec.leaves), np.asarray(rec.n)
        cand = np.where(first[:, :, None] >= 0, first[:, :, None] + step, -1).reshape(len(pad), -1)
        cand = np.where(cand < bvh.num_triangles, cand, -1)
        cand = np.sort(cand, axis=1)
        cand[:, 1:][cand[:, 1:] == cand[:, :-1]] = -1  # a row twice (two leaves' ranges overlap)
        t = np.asarray(t_of(o[pad], d[pad], lo[pad], hi[pad], rows[cand]))[:len(i)]
        way = np.where(cand[:len(i)] >= 0, np.sign(np.einsum("rkj,rj->rk", normal[cand[:len(i)]],
                                                            d[i].astype(np.float64))), 0)
        full = n[:len(i)] > LEAVES
        net_w[i] = np.where(full, OVERFLOW, (np.isfinite(t) * way).sum(axis=1))
        net_e[i] = np.where(full, 0, ((t == lo[i, None]) * way).sum(axis=1))
    return net_w, net_e


def trace_methods(cfg, v, f, r, args, timings):
    """Closest hits of every method on rays r; double hits and parity for trail's methods."""
    import jax
    import trail
    from properties.oracle import Embree

    o = r.origins.astype(np.float32)
    d = r.directions.astype(np.float32)
    bvh = trail.build(v, f, width=args.width)
    fill = (np.zeros(3, np.float32), np.ones(3, np.float32))
    out = {}
    for method, isect in (("trail-watertight", "watertight"), ("trail-fast", "moller-trumbore")):
        def closest(oo, dd, isect=isect):
            h = trail.closest_hit(bvh, oo, dd, stack_size=args.stack_size, intersector=isect)
            return jax.block_until_ready((h.t, h.prim))

        closest(o[:args.batch], d[:args.batch])  # compile
        t0 = time.perf_counter()
        t, prim = batched(closest, (o, d), args.batch, fill)
        timings[f"{cfg}/{method}/closest_s"] = time.perf_counter() - t0

        def window(oo, dd, lo, hi, isect=isect):
            h = trail.all_hits(bvh, oo, dd, stack_size=args.stack_size, tmin=lo, tmax=hi,
                               intersector=isect)
            return jax.block_until_ready((h.n_hits,))

        hit = prim >= 0
        lo = np.where(hit, t, 0).astype(np.float32)
        hi_w = np.where(hit, (t.astype(np.float64) * (1 + WINDOW)).astype(np.float32), -1).astype(np.float32)
        hi_e = np.where(hit, t, -1).astype(np.float32)
        window(o[:args.batch], d[:args.batch], lo[:args.batch], hi_w[:args.batch])
        t0 = time.perf_counter()
        (n_w,) = batched(window, (o, d, lo, hi_w), args.batch, fill + (np.float32(0), np.float32(-1)))
        (n_e,) = batched(window, (o, d, lo, hi_e), args.batch, fill + (np.float32(0), np.float32(-1)))
        several = n_w >= 2
        net_w, net_e = net_crossings(bvh, o, d, lo, np.where(several, hi_w, -1).astype(np.float32),
                                     isect, args.batch, args.stack_size)
        timings[f"{cfg}/{method}/double_hits_s"] = time.perf_counter() - t0
        res = dict(t=t, prim=prim, n_window=n_w, n_exact=n_e, net_window=net_w, net_exact=net_e)
        if args.parity_rays:
            m = min(args.parity_rays, len(o))
            zeros = np.zeros(m, np.float32)
            infs = np.full(m, np.inf, np.float32)
            t0 = time.perf_counter()
            (n_all,) = batched(window, (o[:m], d[:m], zeros, infs), args.batch,
                               fill + (np.float32(0), np.float32(-1)))
            timings[f"{cfg}/{method}/parity_s"] = time.perf_counter() - t0
            res["n_all"] = n_all
        out[method] = res
    emb = Embree(v, f)
    emb.closest_hit(o[:16], d[:16])  # commit the scene
    t0 = time.perf_counter()
    h = emb.closest_hit(o, d)
    timings[f"{cfg}/embree/closest_s"] = time.perf_counter() - t0
    out["embree"] = dict(t=h.t, prim=h.prim)
    return out


def invalid_figures(name, v, f, args, timings):
    """Misses, steps and cost of NaN / inf rays against valid ones through the bounding box."""
    import jax
    import trail
    from properties import rays as rays_mod
    from properties.oracle import Embree

    n = args.invalid_rays
    bad = hc.invalid_rays(v, n, seed=31)
    go, gd = rays_mod.random_rays(v, n, seed=32)
    bvh = trail.build(v, f, width=args.width)
    res = {}
    fill = (np.zeros(3, np.float32), np.ones(3, np.float32), np.float32(0), np.float32(-1))
    for method, isect in (("trail-watertight", "watertight"), ("trail-fast", "moller-trumbore")):
        def call(oo, dd, lo, hi, isect=isect):
            h = trail.closest_hit(bvh, oo, dd, stack_size=args.stack_size, tmin=lo, tmax=hi,
                                  intersector=isect, stats=True)
            return jax.block_until_ready((h.prim, h.t, h.stats.steps, h.stats.exhausted))

        arrays_bad = (bad.origins.astype(np.float32), bad.directions.astype(np.float32),
                      bad.tmin.astype(np.float32), bad.tmax.astype(np.float32))
        arrays_good = (go.astype(np.float32), gd.astype(np.float32), np.zeros(n, np.float32),
                       np.full(n, np.inf, np.float32))
        call(*(a[:args.batch] for a in arrays_bad))
        best = {}
        for label, arrays in (("invalid", arrays_bad), ("valid", arrays_good)):
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                prim, t, steps, exhausted = batched(call, arrays, args.batch, fill)
                times.append(time.perf_counter() - t0)
            best[label] = min(times)
            res[f"{method}/{label}"] = dict(
                rays=n, hits=int((prim >= 0).sum()), steps_mean=float(steps.mean()),
                steps_max=int(steps.max()), exhausted=int(exhausted.sum()), seconds=best[label])
        res[f"{method}/cost_ratio"] = best["invalid"] / best["valid"]
        inv = bad.kind == hc.KIND["invalid"]
        res[f"{method}/invalid_steps_max"] = int(batched(call, arrays_bad, args.batch, fill)[2][inv].max())
    emb = Embree(v, f)
    emb.closest_hit(go[:16], gd[:16])
    t0 = time.perf_counter()
    hb = emb.closest_hit(bad.origins, bad.directions, tmin=bad.tmin, tmax=bad.tmax)
    tb = time.perf_counter() - t0
    t0 = time.perf_counter()
    emb.closest_hit(go, gd)
    tg = time.perf_counter() - t0
    res["embree/invalid"] = dict(rays=n, hits=int((hb.prim >= 0).sum()), seconds=tb,
                                 note="properties.oracle screens invalid rays before Embree sees them")
    res["embree/cost_ratio"] = tb / tg
    timings[f"{name}/invalid_s"] = sum(v_["seconds"] for k_, v_ in res.items()
                                       if isinstance(v_, dict) and "seconds" in v_)
    return res


# --------------------------------------------------------------------------------- float64 stage

def x64_worker(manifest):
    """Runs in a subprocess with JAX_ENABLE_X64=1: for every configuration, float64 closest hits
    and the float64 t of each method's primitive."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import trail
    from trail import intersect

    jobs = json.loads(pathlib.Path(manifest).read_text())
    for job in jobs:
        z = np.load(job["rays"])
        v, f = z["vertices"], z["faces"]
        bvh = trail.build(v, f, width=job["width"], dtype=np.float64)
        o, d = z["origins"].astype(np.float64), z["directions"].astype(np.float64)
        batch = job["batch"]
        fill = (np.zeros(3), np.ones(3))

        def closest(oo, dd):
            h = trail.closest_hit(bvh, oo, dd, stack_size=job["stack_size"])
            return jax.block_until_ready((h.t, h.prim))

        t0 = time.perf_counter()
        t64, p64 = batched(closest, (o, d), batch, fill)
        seconds = time.perf_counter() - t0
        tri64 = jnp.asarray(v[f], jnp.float64)

        @jax.jit
        @jax.vmap
        def t_of(oo, dd, p):
            ray = intersect.make_ray(oo, dd, jnp.float64(0), jnp.float64(jnp.inf))
            t, _, _ = intersect.triangles(ray, tri64[jnp.maximum(p, 0)][None], "watertight")
            return jnp.where(p >= 0, t[0], jnp.inf)

        extra = {}
        for m in job["methods"]:
            (extra[m],) = batched(lambda a, b, c: (t_of(a, b, c),), (o, d, z[f"prim_{m}"]), batch,
                                  fill + (np.int32(-1),))
        np.savez(job["out"], t64=t64, prim64=p64, seconds=seconds,
                 **{f"t64_of_{m}": x for m, x in extra.items()})
        print(f"x64: {job['config']} done in {seconds:.1f} s", flush=True)


# --------------------------------------------------------------------------------- figures

def near_triangle(v, f, prim, o, d, t64):
    """bool [n]: the float64 hit point o + t64 d lies within NEAR float32 ulps (of the largest
    coordinate of the origin and the hit point) of triangle prim (prim >= 0, t64 finite)."""
    ok = (prim >= 0) & np.isfinite(t64)
    out = np.zeros(len(prim), bool)
    i = np.flatnonzero(ok)
    if not i.size:
        return out
    p = o[i] + t64[i, None] * d[i]
    tri = v[f[prim[i]]]
    dist = np.sqrt(hc._sq_dist_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2]))
    scale = np.maximum(np.abs(o[i]).max(axis=1), np.abs(p).max(axis=1))
    out[i] = dist <= NEAR * ulp32(scale)
    return out


NEAR = 8


def _line_segment_distance(o, d, a, b):
    """Distance from the lines o + s d (s real) to the segments a-b, row by row (float64 [n, 3])."""
    e = b - a
    w = o - a
    dd, ee, de = (d * d).sum(1), (e * e).sum(1), (d * e).sum(1)
    dw, ew = (d * w).sum(1), (e * w).sum(1)
    den = dd * ee - de * de
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(den > 1e-300 * dd * ee, (dd * ew - de * dw) / den, 0.0)
    u = np.clip(np.nan_to_num(u), 0.0, 1.0)
    q = a + u[:, None] * e  # the segment point; then the nearest line point to it
    s_ = ((q - o) * d).sum(1) / np.where(dd > 0, dd, 1.0)
    return np.linalg.norm(o + s_[:, None] * d - q, axis=1)


def grazes(v, f, prim, o, d):
    """bool [n]: the ray's line passes within NEAR float32 ulps (of the largest coordinate of the
    origin and the triangle) of an edge of triangle prim (prim >= 0): whether float32 arithmetic
    can decide that triangle at all."""
    out = np.zeros(len(prim), bool)
    i = np.flatnonzero(prim >= 0)
    if not i.size:
        return out
    tri = v[f[prim[i]]]
    dist = np.min([_line_segment_distance(o[i], d[i], tri[:, k], tri[:, (k + 1) % 3]) for k in range(3)],
                  axis=0)
    scale = np.maximum(np.abs(o[i]).max(axis=1), np.abs(tri).max(axis=(1, 2)))
    out[i] = dist <= NEAR * ulp32(scale)
    return out


def method_figures(r, res, gt, parity_rays, exact, v, f):
    kinds = {k: r.kind == hc.KIND[k] for k in KIND_NAMES + DIRECTION_KINDS}
    out = {}
    for method, x in res.items():
        prim, t = x["prim"], x["t"].astype(np.float64)
        miss = prim < 0
        fig = dict(rays=len(prim), misses=int(miss.sum()), misses_per_million=per_million(miss.sum(), len(prim)))
        for k, sel in kinds.items():
            fig[f"misses_{k}"] = int((miss & sel).sum())
            fig[f"rays_{k}"] = int(sel.sum())
        if "n_window" in x:
            several_w, several_e = x["n_window"] >= 2, x["n_exact"] >= 2
            if "net_window" in x:  # a crossing counted twice; else (older work files) any two hits
                dw, de = several_w & (np.abs(x["net_window"]) >= 2), several_e & (np.abs(x["net_exact"]) >= 2)
            else:
                dw, de = several_w, several_e
            touch = several_w & ~dw
            fig.update(double_window=int(dw.sum()), double_window_per_million=per_million(dw.sum(), len(prim)),
                       double_exact=int(de.sum()), double_exact_per_million=per_million(de.sum(), len(prim)),
                       touch=int(touch.sum()), touch_per_million=per_million(touch.sum(), len(prim)))
            for k, sel in kinds.items():
                fig[f"double_window_{k}"] = int((dw & sel).sum())
                fig[f"double_exact_{k}"] = int((de & sel).sum())
                fig[f"touch_{k}"] = int((touch & sel).sum())
        if "n_all" in x:
            m = len(x["n_all"])
            odd = (x["n_all"] % 2) == 1
            fig.update(parity_rays=int(m), parity_errors=int((~odd).sum()),
                       parity_errors_per_million=per_million((~odd).sum(), m))
            for k, sel in kinds.items():
                fig[f"parity_rays_{k}"] = int(sel[:m].sum())
                fig[f"parity_errors_{k}"] = int((~odd & sel[:m]).sum())
        if gt is not None:
            p64, t64 = gt["prim64"], gt["t64"]
            tm = gt[f"t64_of_{method}"]
            agree = prim == p64
            differ = (~agree) & (prim >= 0) & (p64 >= 0)
            same_t = np.abs(tm - t64) <= WINDOW * np.abs(t64)
            near = near_triangle(v, f, np.where(differ, prim, -1), r.origins, r.directions, t64)
            tie = differ & (same_t | near)
            rest = differ & ~tie
            graze = rest & (grazes(v, f, np.where(rest, prim, -1), r.origins, r.directions)
                            | grazes(v, f, np.where(rest, p64, -1), r.origins, r.directions))
            wrong = (~agree) & (prim >= 0) & ~tie & ~graze
            fig.update(gt_misses=int((p64 < 0).sum()), agree=int(agree.sum()), ties=int(tie.sum()),
                       ties_same_t=int((differ & same_t).sum()), ties_near=int((differ & near).sum()),
                       grazes=int(graze.sum()), grazes_per_million=per_million(graze.sum(), len(prim)),
                       grazes_earlier=int((graze & (t < t64)).sum()),
                       wrong=int(wrong.sum()), wrong_per_million=per_million(wrong.sum(), len(prim)),
                       ties_per_million=per_million(tie.sum(), len(prim)))
            for k, sel in kinds.items():
                fig[f"wrong_{k}"] = int((wrong & sel).sum())
                fig[f"ties_{k}"] = int((tie & sel).sum())
                fig[f"grazes_{k}"] = int((graze & sel).sum())
                fig[f"wrong_per_million_{k}"] = per_million((wrong & sel).sum(), sel.sum())
            fig["wrong_rays"] = np.flatnonzero(wrong)[:20].tolist()
            both = agree & (prim >= 0)
            fig["t_ulps"] = percentiles(np.abs(t[both] - t64[both]) / ulp32(t64[both]))
        out[method] = fig
    out["exact_vertex_aim"] = float(exact[kinds["vertex"]].mean()) if kinds["vertex"].any() else None
    for method, x in res.items():   # misses of exactly / inexactly aimed vertex rays
        miss = x["prim"] < 0
        out[method]["misses_vertex_exact_aim"] = int((miss & kinds["vertex"] & exact).sum())
    return out


def table(results, invalid):
    lines = []
    head = (f"{'mesh':8s} {'placement':11s} {'method':17s} {'rays':>8s} {'miss/M':>8s} {'rnd':>5s} "
            f"{'vtx':>5s} {'edge':>5s} {'dbl/M':>8s} {'dblx/M':>8s} {'touch/M':>8s} {'par/M':>8s} {'wrong/M':>8s} "
            f"{'graze/M':>8s} {'tie/M':>8s} {'ulp50':>6s} {'ulp99':>6s} {'ulp999':>7s} {'ulpmax':>9s}")
    lines.append(head)
    lines.append("-" * len(head))
    fmt = lambda x, w, p=1: (f"{x:{w}.{p}f}" if x is not None else " " * (w - 1) + "-")  # noqa: E731
    for cfg, figs in results.items():
        mesh, place = cfg.split("/")
        for method in ("trail-watertight", "trail-fast", "embree"):
            fg = figs[method]
            u = fg.get("t_ulps", {})
            lines.append(
                f"{mesh:8s} {place:11s} {method:17s} {fg['rays']:8d} {fg['misses_per_million']:8.1f} "
                f"{fg['misses_random']:5d} {fg['misses_vertex']:5d} {fg['misses_edge']:5d} "
                f"{fmt(fg.get('double_window_per_million'), 8)} {fmt(fg.get('double_exact_per_million'), 8)} "
                f"{fmt(fg.get('touch_per_million'), 8)} "
                f"{fmt(fg.get('parity_errors_per_million'), 8)} {fmt(fg.get('wrong_per_million'), 8)} "
                f"{fmt(fg.get('grazes_per_million'), 8)} {fmt(fg.get('ties_per_million'), 8)} "
                f"{fmt(u.get('median'), 6, 2)} {fmt(u.get('p99'), 6, 1)} {fmt(u.get('p999'), 7, 1)} "
                f"{fmt(u.get('max'), 9, 1)}")
    lines.append("")
    lines.append("per ray kind (random / vertex / edge): misses, double hits (window), touches, parity "
                 "errors, wrong primitives, grazes, ties; counts")
    for cfg, figs in results.items():
        for method in ("trail-watertight", "trail-fast", "embree"):
            fg = figs[method]
            cell = lambda key: "/".join(str(fg.get(f"{key}_{k}", "-")) for k in KIND_NAMES)  # noqa: E731
            lines.append(f"{cfg:22s} {method:17s} miss {cell('misses'):>14s}  dbl {cell('double_window'):>20s}  "
                         f"touch {cell('touch'):>14s}  "
                         f"par {cell('parity_errors'):>14s}  wrong {cell('wrong'):>14s}  graze {cell('grazes'):>14s}  "
                         f"tie {cell('ties'):>18s}")
        lines.append(f"{cfg:22s} exact vertex aim: {figs['exact_vertex_aim']:.3f}")
    if any(f"rays_{DIRECTION_KINDS[0]}" in figs["trail-watertight"] for figs in results.values()):
        lines.append("")
        lines.append("per direction class (" + " / ".join(c for c in hc.DIRECTION_CLASSES)
                     + "; rays from inside, --directions): rays, misses, double hits (window), parity errors")
        for cfg, figs in results.items():
            for method in ("trail-watertight", "trail-fast", "embree"):
                fg = figs[method]
                cell = lambda key: "/".join(str(fg.get(f"{key}_{k}", "-")) for k in DIRECTION_KINDS)  # noqa: E731
                lines.append(f"{cfg:22s} {method:17s} rays {cell('rays'):>24s}  miss {cell('misses'):>16s}  "
                             f"dbl {cell('double_window'):>16s}  par {cell('parity_errors'):>16s}")
    if invalid:
        lines.append("")
        lines.append(f"{'mesh':8s} {'method':17s} {'invalid rays':>12s} {'hits':>5s} {'steps max':>9s} "
                     f"{'valid steps':>11s} {'cost ratio':>10s}")
        for mesh, res in invalid.items():
            for method in ("trail-watertight", "trail-fast"):
                b, g = res[f"{method}/invalid"], res[f"{method}/valid"]
                lines.append(f"{mesh:8s} {method:17s} {b['rays']:12d} {b['hits']:5d} "
                             f"{res[f'{method}/invalid_steps_max']:9d} {g['steps_mean']:11.1f} "
                             f"{res[f'{method}/cost_ratio']:10.3f}")
            e = res["embree/invalid"]
            lines.append(f"{mesh:8s} {'embree':17s} {e['rays']:12d} {e['hits']:5d} {'-':>9s} {'-':>11s} "
                         f"{res['embree/cost_ratio']:10.3f}")
    return "\n".join(lines)


def markdown(report) -> str:
    """The README's table: misses from inside per configuration and method (counts out of the
    rays per configuration; random / vertex / edge), double hits and wrong primitives per
    million, t error p99 in ulps; and the NaN/inf rays."""
    res = report["results"]
    n = report["rays_per_config"]
    lines = [f"{n:,} rays from inside per mesh and placement (a third random, a third at vertices, "
             "a third at edge midpoints); misses are counts (random/vertex/edge), the rest per million "
             "rays or in float32 ulps against the float64 watertight traversal:", "",
             "| mesh | placement | " + " | ".join(f"{m} misses" for m in METHODS)
             + " | watertight double hits /M | wrong prim /M (wt, fast, embree) | t ulps p99 (wt, fast, embree) |",
             "|---|---|" + "---:|" * (len(METHODS) + 3)]
    for cfg, figs in res.items():
        mesh, place = cfg.split("/")
        miss = [f"{figs[m]['misses']} ({'/'.join(str(figs[m][f'misses_{k}']) for k in KIND_NAMES)})"
                for m in METHODS]
        wrong = ", ".join(f"{figs[m].get('wrong_per_million', float('nan')):.1f}" for m in METHODS)
        ulps = ", ".join(f"{figs[m].get('t_ulps', {}).get('p99', float('nan')):.1f}" for m in METHODS)
        dbl = figs["trail-watertight"].get("double_window_per_million", float("nan"))
        lines.append(f"| {mesh} | {place} | " + " | ".join(miss) + f" | {dbl:,.0f} | {wrong} | {ulps} |")
    inv = report.get("invalid") or {}
    if inv:
        lines += ["", "| mesh | NaN/inf/empty rays | hits (wt, fast, embree) | steps max (wt) | "
                  "cost per ray vs a valid ray (wt, embree) |", "|---|---:|---|---:|---|"]
        for mesh, r in inv.items():
            hits = ", ".join(str(r[f"{m}/invalid"]["hits"]) for m in METHODS)
            lines.append(f"| {mesh} | {r['trail-watertight/invalid']['rays']:,} | {hits} | "
                         f"{r['trail-watertight/invalid_steps_max']} | "
                         f"{r['trail-watertight/cost_ratio']:.2f}, {r['embree/cost_ratio']:.2f} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------- main

METHODS = ("trail-watertight", "trail-fast", "embree")


def refigure(out):
    """Recompute results from the work files next to ``out`` and rewrite the JSON and table."""
    report = json.loads(out.read_text())
    work = out.with_suffix("").parent / (out.with_suffix("").name + "-work")
    for cfg in list(report["results"]):
        mesh, place = cfg.split("/")
        z = dict(np.load(work / f"{mesh}_{place}.npz"))
        r = hc.Rays(z["origins"], z["directions"], np.zeros(len(z["kind"])),
                    np.full(len(z["kind"]), np.inf), z["kind"], z["target"])
        res = {}
        for m in METHODS:
            res[m] = {key[: -len(m) - 1]: a for key, a in z.items() if key.endswith("_" + m)}
        gt_path = work / f"{mesh}_{place}_x64.npz"
        gt = dict(np.load(gt_path)) if gt_path.exists() else None
        report["results"][cfg] = method_figures(r, res, gt, report["parity_rays"], z["exact"],
                                                z["vertices"], z["faces"])
    report["refigured"] = True
    out.write_text(json.dumps(report, indent=1))
    text = table(report["results"], report["invalid"])
    out.with_suffix(".txt").write_text(report["command"] + "\n\n" + text + "\n")
    print(text)
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rays", type=int, default=1_000_000, help="rays per configuration (default 1M)")
    p.add_argument("--quick", action="store_true",
                   help="a small run: 6000 rays per configuration, smaller pools and side figures")
    p.add_argument("--meshes", default=",".join(MESHES))
    p.add_argument("--placements", default=",".join(PLACEMENTS))
    p.add_argument("--pool", type=int, default=4096, help="interior origins per configuration")
    p.add_argument("--width", type=int, default=6)
    p.add_argument("--stack-size", type=int, default=5)
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--parity-rays", type=int, default=65536,
                   help="rays per configuration for the parity count (all hits on [0, inf)); 0: skip")
    p.add_argument("--invalid-rays", type=int, default=65536, help="NaN/inf rays per mesh; 0: skip")
    p.add_argument("--no-x64", action="store_true", help="skip the float64 ground truth")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--directions", type=float, default=0.0,
                   help="this fraction of each configuration's rays from properties.hard_cases."
                        "direction_rays (zero, -0, subnormal, tiny components, axis rays; issue 28), "
                        "reported per class (default 0: the rays as before)")
    p.add_argument("--out", default=str(ROOT / "out" / "stability.json"))
    p.add_argument("--refigure", action="store_true",
                   help="recompute the figures and the table from the saved work files of --out "
                        "(no tracing; for a changed classification)")
    p.add_argument("--markdown", action="store_true",
                   help="print the README's markdown table from the JSON at --out (no tracing)")
    p.add_argument("--x64-worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(pathlib.Path(args.out).read_text())))
        return 0
    if args.x64_worker:
        return x64_worker(args.x64_worker)
    if args.refigure:
        return refigure(pathlib.Path(args.out))
    if args.quick:
        args.rays, args.pool = min(args.rays, 6000), min(args.pool, 256)
        args.parity_rays = min(args.parity_rays, 2048)
        args.invalid_rays = min(args.invalid_rays, 4096)
    out = pathlib.Path(args.out)
    work = out.with_suffix("").parent / (out.with_suffix("").name + "-work")
    work.mkdir(parents=True, exist_ok=True)
    from trail import scene

    started = time.time()
    timings, results, invalid = {}, {}, {}
    meshes = [m for m in args.meshes.split(",") if m]
    placements = [q for q in args.placements.split(",") if q]
    command = " ".join([sys.executable] + sys.argv)

    def write(final=False):
        """The JSON and the table so far (after every configuration: a long run that is stopped
        keeps what it finished)."""
        import jax

        timings["total_s"] = time.time() - started
        report = dict(command=command, complete=final, rays_per_config=args.rays, pool=args.pool,
                      width=args.width, stack_size=args.stack_size, batch=args.batch,
                      parity_rays=args.parity_rays, invalid_rays=args.invalid_rays, window=WINDOW,
                      near_ulps=NEAR, jax=jax.__version__, cpu_count=os.cpu_count(),
                      results=results, invalid=invalid, timings=timings)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=1))
        text = table(results, invalid)
        out.with_suffix(".txt").write_text(command + "\n\n" + text + "\n")
        return text

    for mesh in meshes:
        v0, f = scene.load(mesh)
        for place in placements:
            cfg = f"{mesh}/{place}"
            v = hc.as_dtype(hc.transform(v0, **hc.TRANSFORMS[place]))
            t0 = time.perf_counter()
            pool = hc.interior_points(v, f, args.pool, seed=args.seed + 1)
            m = int(round(args.rays * args.directions))
            r = hc.inside_rays(v, f, args.rays - m, seed=args.seed + 2, origins=pool)
            if m:  # the direction classes first: the parity rays are the first --parity-rays
                r = hc.concat(hc.direction_rays(v, f, m, seed=args.seed + 3, origins=pool), r)
            timings[f"{cfg}/rays_s"] = time.perf_counter() - t0
            res = trace_methods(cfg, v, f, r, args, timings)
            exact = hc.exact_aim(r, v)
            gt = None
            path = work / f"{mesh}_{place}.npz"
            np.savez(path, vertices=v, faces=f, origins=r.origins, directions=r.directions,
                     kind=r.kind, target=r.target, exact=exact,
                     **{f"prim_{m}": x["prim"].astype(np.int32) for m, x in res.items()},
                     **{f"{key}_{m}": a for m, x in res.items() for key, a in x.items() if key != "prim"})
            if not args.no_x64:
                job = dict(config=cfg, rays=str(path), out=str(work / f"{mesh}_{place}_x64.npz"),
                           width=args.width, stack_size=args.stack_size, batch=args.batch,
                           methods=list(res))
                manifest = work / f"{mesh}_{place}.json"
                manifest.write_text(json.dumps([job]))
                t0 = time.perf_counter()
                env = dict(os.environ, JAX_ENABLE_X64="1")
                subprocess.run([sys.executable, __file__, "--x64-worker", str(manifest)], check=True,
                               env=env)
                timings[f"{cfg}/x64_s"] = time.perf_counter() - t0
                gt = dict(np.load(job["out"]))
            results[cfg] = method_figures(r, res, gt, args.parity_rays, exact, v, f)
            write()
            print(f"{cfg}: {len(r)} rays, {time.time() - started:.0f} s elapsed", flush=True)
    if args.invalid_rays:
        for mesh in meshes:
            v0, f = scene.load(mesh)
            invalid[mesh] = invalid_figures(mesh, hc.as_dtype(v0), f, args, timings)
            write()
    text = write(final=True)
    print(text)
    print(f"\nwrote {out} and {out.with_suffix('.txt')}; total {timings['total_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
