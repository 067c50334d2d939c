"""Before/after: R(5) and F on the same bunny rays with two source trees of trail, run in
alternating subprocesses (A, B, A, B), rays per process CPU-second (the machine is shared:
wall time includes waiting for a core), and whether the two trees return the same bits (and on
how many rays they differ, where they do).

    mkdir -p out/before && git archive <commit> | tar -x -C out/before
    python scripts/ab_speed.py out/before . --rays 65536 --kinds camera,diffuse,shadow
    python scripts/ab_speed.py out/before . --rays 65536 --all-hits   # + trail.all_hits rows

``--all-hits`` adds, for every kind but shadow, ``trail.all_hits`` over [0, inf) with R(5) and
F (rows "all R(5)", "all F"; their n_hits compared as well).
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np

WORKER = r'''
import sys, time, numpy as np, jax, jax.numpy as jnp
import trail
from properties import bench
n, out, kinds, all_hits = int(sys.argv[1]), sys.argv[2], sys.argv[3].split(","), sys.argv[4] == "1"
v, f = trail.load("bunny"); bvh = trail.build(v, f, width=6)
res = {}
for kind in kinds:
    rs = bench.make_rays(v, f, kind, n)
    o, d = jnp.asarray(rs.origins, jnp.float32), jnp.asarray(rs.directions, jnp.float32)
    tm = None if rs.tmax is None else jnp.asarray(rs.tmax, jnp.float32)
    configs = [("R(5)", 5), ("F", None)]
    if all_hits and kind != "shadow":
        configs += [("all R(5)", 5), ("all F", None)]
    for name, k in configs:
        if name.startswith("all"):
            fn = lambda: trail.all_hits(bvh, o, d, stack_size=k)
        elif kind == "shadow":
            fn = lambda: trail.any_hit(bvh, o, d, stack_size=k, tmax=tm)
        elif k is None:
            fn = lambda: trail.closest_hit_full_stack(bvh, o, d)
        else:
            fn = lambda: trail.closest_hit(bvh, o, d, stack_size=k)
        c0 = time.process_time(); h = jax.block_until_ready(fn()); first = time.process_time() - c0
        best = 1e9
        for _ in range(3):
            c0 = time.process_time(); h = jax.block_until_ready(fn()); best = min(best, time.process_time() - c0)
        for field in ("t", "prim", "u", "v") + (("n_hits",) if name.startswith("all") else ()):
            res[f"{kind}/{name}/{field}"] = np.asarray(getattr(h, field))
        res[f"{kind}/{name}/rps"] = n / best
        res[f"{kind}/{name}/first"] = first
np.savez(out, **res)
'''


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("before")
    ap.add_argument("after")
    ap.add_argument("--rays", type=int, default=65536)
    ap.add_argument("--kinds", default="camera,diffuse,shadow")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--all-hits", action="store_true", help="also time trail.all_hits (R(5), F)")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="ab-")
    runs = {"before": [], "after": []}
    for r in range(a.rounds):
        for tag in ("before", "after"):
            root = os.path.abspath(getattr(a, tag))
            out = os.path.join(tmp, f"{tag}{r}.npz")
            env = dict(os.environ, PYTHONPATH=root)
            subprocess.run([sys.executable, "-c", WORKER, str(a.rays), out, a.kinds,
                            "1" if a.all_hits else "0"], cwd=root, env=env, check=True)
            runs[tag].append(np.load(out))
    b, n = runs["before"][0], runs["after"][0]
    def raw(x):
        return x.view(np.uint32) if x.dtype == np.float32 else x

    differ = {k: int((raw(b[k]) != raw(n[k])).sum()) for k in b.files
              if k.split("/")[-1] in ("t", "prim", "u", "v", "n_hits")}
    same = [k for k, c in differ.items() if c]
    print(f"bit-identical: {not same}" + (" (differ: " + ", ".join(
        f"{k} on {differ[k]} of {len(b[k])} rays" for k in same) + ")" if same else ""))
    print("| rays | config | before rays/CPU-s | after | after/before | first call CPU-s before, after |")
    print("|---|---|---:|---:|---:|---|")
    for k in b.files:
        if k.endswith("/rps"):
            kind, name, _ = k.split("/")
            x = max(r[k] for r in runs["before"])
            y = max(r[k] for r in runs["after"])
            fb = min(r[f"{kind}/{name}/first"] for r in runs["before"])
            fa = min(r[f"{kind}/{name}/first"] for r in runs["after"])
            print(f"| {kind} | {name} | {x:,.0f} | {y:,.0f} | {y / x:.2f} | {fb:.1f}, {fa:.1f} |")


if __name__ == "__main__":
    main()
