#!/usr/bin/env python
"""One speed-against-error figure and table from a bench run and a stability run.

    trail bench bunny                        # writes out/bench/bench-bunny-w6.json
    python scripts/stability.py              # writes out/stability.json
    python scripts/speed_vs_error.py         # docs/speed_vs_error.png and the markdown table

Speed is rays/s of camera rays in the bench run (float32 rows timed in the run; x64 rows timed
in the float64 reference subprocess of the same run). Errors, against the float64 watertight
reference of the bench (F, x64): the wrong-primitive rate and the 99th percentile of the t error
in float32 ulps, on the bench's camera rays; and from the stability run, the miss rate from
inside closed meshes on the hard-case sets (rays at vertices, edge midpoints and random, over
every mesh and placement), for the methods it runs: trail's watertight test (R(5)), trail's
fast Moller-Trumbore test (R(5)+MT) and Embree.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
HARD = {"trail-watertight": "R(5)", "trail-fast": "R(5)+MT", "embree": "embree"}


def hard_miss_rates(stab):
    out = {}
    for method in HARD:
        miss = rays = 0
        for res in stab["results"].values():
            if method in res:
                miss += res[method]["misses"]
                rays += res[method]["rays"]
        if rays:
            out[method] = (miss, rays)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bench", default=str(ROOT / "out" / "bench" / "bench-bunny-w6.json"))
    ap.add_argument("--stability", default=str(ROOT / "out" / "stability.json"))
    ap.add_argument("--kind", default="camera")
    ap.add_argument("--out", default=str(ROOT / "docs" / "speed_vs_error.png"))
    a = ap.parse_args(argv)
    bench = json.loads(pathlib.Path(a.bench).read_text())
    stab = json.loads(pathlib.Path(a.stability).read_text())
    acc = bench["accuracy"][a.kind]["rows"]
    speed = {n: r["rays_per_s"] for n, r in bench["kinds"][a.kind]["rows"].items()}
    hard = hard_miss_rates(stab)

    lines = [f"| configuration | run | rays/s | wrong prim | t ulps p99 | hard-case misses |",
             "|---|---|---:|---:|---:|---:|"]
    for r in acc:
        miss = ""
        for method, name in HARD.items():
            if name == r["name"] and r["run"] == "float32" and method in hard:
                m, n = hard[method]
                miss = f"{m} / {n:,} ({1e6 * m / n:.1f} per M)"
        p99 = r.get("t_ulps_p99")
        lines.append(f"| {r['name']} | {r['run']} | {r['rays_per_s']:,.0f} | {r['wrong_prim_rate']:.2e} "
                     f"| {'-' if p99 is None else f'{p99:.2f}'} | {miss} |")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    options = ("R(5)", "R(5)+MT", "R(5)+compressed", "R(5)+distance", "R(5)+parent", "F", "F+cull",
               "R(5) f64 watertight", "R(5) f64 MT", "R(5) f32 watertight (x64 edges)", "embree")
    wrong = max(r["wrong_prim_rate"] for r in acc)
    fig, ax = plt.subplots(1, 2, figsize=(14, 5.2))
    for method, name in HARD.items():
        if method in hard and name in speed:
            m_, n_ = hard[method]
            ax[0].scatter([speed[name]], [1e6 * m_ / n_], s=60, color="C2" if method != "embree" else "C1")
            ax[0].annotate(f"{name} ({method}): {m_:,} of {n_:,}", (speed[name], 1e6 * m_ / n_),
                           fontsize=8, xytext=(8, 10 if m_ == 0 else -14), textcoords="offset points")
    markers = "ovs^D<>phX*P"
    for i, r in enumerate(r for r in acc if r["name"] in options and r.get("t_ulps_p99") is not None):
        f64 = r["run"] != "float32"
        ax[1].scatter([r["rays_per_s"]], [r["t_ulps_p99"]], marker=markers[i % len(markers)], s=55,
                      color=f"C{i % 10}", label=f"{r['name']}{' (x64 run)' if f64 else ''}: "
                      f"{r['rays_per_s'] / 1e3:,.0f}k rays/s, p99 {r['t_ulps_p99']:.2f}")
    ax[1].legend(fontsize=7, loc="center right")
    ax[0].set_title("misses from inside closed meshes, per million rays (hard cases: rays at vertices,\n"
                    "edge midpoints and random; torus, fandisk, box x 4 placements)", fontsize=9)
    ax[1].set_title(f"t error, 99th percentile, float32 ulps of the float64 reference ({a.kind} rays);\n"
                    f"wrong-primitive rate: {wrong:.0e} for every option", fontsize=9)
    for axis, lin in zip(ax, (1.0, 0.5)):
        axis.set_xscale("log")
        axis.set_yscale("symlog", linthresh=lin)
        axis.set_ylim(bottom=-0.05 * lin)
        axis.set_xlabel("rays / s (camera rays, one core; Embree one thread)")
        axis.grid(alpha=0.3)
    m = bench["machine"]
    fig.suptitle(f"speed against error: {bench['mesh']['name']}, width {bench['bvh']['width']}, "
                 f"{bench['params']['rays']} rays per kind; {m.get('cpu_model')} ({m.get('jax_backend')}); "
                 f"stability: {stab['rays_per_config']:,} rays per mesh and placement", fontsize=9)
    fig.tight_layout()
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
