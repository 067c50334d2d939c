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

    fig, ax = plt.subplots(1, 3, figsize=(17, 5))
    for r in acc:
        x = r["rays_per_s"]
        mk = "o" if r["run"] == "float32" else "s"
        for i, key in enumerate(("wrong_prim_rate", "t_ulps_p99")):
            y = r.get(key)
            if y is None or not x:
                continue
            ax[i].scatter([x], [y], marker=mk, color="C0" if r["run"] == "float32" else "C3")
            ax[i].annotate(r["name"] + ("" if r["run"] == "float32" else " (x64)"), (x, y),
                           fontsize=7, xytext=(3, 3), textcoords="offset points")
    for method, name in HARD.items():
        if method in hard and name in speed:
            m, n = hard[method]
            ax[2].scatter([speed[name]], [1e6 * m / n], color="C2")
            ax[2].annotate(f"{method} ({name})", (speed[name], 1e6 * m / n), fontsize=8,
                           xytext=(3, 3), textcoords="offset points")
    titles = (f"wrong primitive vs float64 ({a.kind} rays)", f"t error p99, float32 ulps ({a.kind})",
              "misses from inside closed meshes, per million\n(hard cases: vertices, edges, random; "
              "all placements)")
    for axis, title, lin in zip(ax, titles, (1e-6, 1.0, 1.0)):
        axis.set_xscale("log")
        axis.set_yscale("symlog", linthresh=lin)
        axis.set_ylim(bottom=0)
        axis.set_xlabel("rays / s")
        axis.set_title(title, fontsize=9)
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
