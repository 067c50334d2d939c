"""A deep crack hunt (issues 14, 23): rays from strictly inside closed meshes, at every placement, must
hit, and cross the surface an odd number of times.

    nice -n 10 timeout 14400 python scripts/crack_hunt.py                   # 10^7 rays
    python scripts/crack_hunt.py --rays 200000 --cad 2 --placements identity,offset-1e4
    python scripts/crack_hunt.py --markdown                                 # table from --out

Meshes: every closed mesh of ``--scenes`` (default ``../shared/scenes`` beside the checkout: box, counter,
fandisk, featuretype, torus; without that folder the embedded meshes of ``trail/data``; closed = every edge's uses cancel, :func:`properties.hard_cases.edge_balance`)
and ``--cad`` generated CAD-like meshes (:func:`properties.hard_cases.cad_mesh`: T-junctions
closed by exactly degenerate slivers, coplanar overlaps, duplicated faces, zero-area triangles).
Placements: every one of :data:`properties.hard_cases.PLACEMENTS` (offsets of 1e2 ... 1e6 extents,
scales of 1e-6 ... 1e6; the CAD meshes placed exactly, :func:`properties.hard_cases.place` with
``lattice=True``; vertices rounded to float32, what the BVH stores and Embree is given).

Rays: ``--rays`` in all, split evenly over the (mesh, placement) pairs. Origins come from a pool of
``--pool`` interior points per pair (winding number 1 within 1e-6, at least ``--margin`` of the
bounding-box diagonal from the surface: :func:`properties.hard_cases.interior_points`); every ray
starts there, tmin = 0, tmax = inf, so every ray must hit. Real meshes get
:func:`properties.hard_cases.inside_rays` (a third random, a third aimed exactly at vertices, a
third at edge midpoints); CAD meshes half those and half
:func:`properties.hard_cases.tjunction_rays` (exactly at T-junction vertices, at points of split
edges, a few ulps past the vertices). A fraction ``--directions`` (default 0.4) of every pair's rays
are :func:`properties.hard_cases.direction_rays` instead: the direction classes (an exactly +0,
-0, float32-subnormal or tiny component, axis rays), each aimed at a vertex or edge midpoint whose
coordinate the origin shares, the origin still inside with the margin; the table by ray kind
gives their misses and double hits per placement.

Methods: trail's :func:`trail.closest_hit` (R(k), k = ``--stack-size``, watertight test, BVH
width ``--width``), and Embree 4 called directly through embreex as a user would
(``EmbreeScene(robust=True)``, ``TriangleMesh``, ``scene.run(origins, directions)``: primID -1 is a
miss). A miss is a ray with no hit. Embree's own ``verify`` tool fails its watertight test above
20 misses per million. A **double hit** (trail only) is a ray whose :func:`trail.all_hits` count
over [0, inf) (R(k), the same BVH) is even and not 0: a ray from inside crosses a closed surface
an odd number of times (its winding number's parity, T-junction slivers, overlaps and duplicates
included), so an even count means a crossing was counted twice (both triangles of a shared edge,
several of a fan) or one was missed beside another. Timings are wall-clock per method (the
machine may be shared; trail's includes the all-hits pass).

Writes ``--out`` (JSON, every count and timing; the table beside it as .md) and prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from properties import hard_cases as hc  # noqa: E402

from trail.scene import shared_scenes  # noqa: E402

# the meshes of a shared/scenes folder beside the checkout when there is one (the two large
# ones, counter and cycloidal, are only there), else the five embedded in trail/data
SHARED = shared_scenes()[0].parent if shared_scenes() else pathlib.Path(__file__).resolve().parents[1] / "trail" / "data"
CAD_CELLS = ((2, 2, 1), (2, 2, 2), (3, 2, 2), (2, 1, 2))  # cycled over the --cad meshes


@dataclasses.dataclass
class Mesh:
    name: str
    vertices: np.ndarray  # float64, unplaced
    faces: np.ndarray
    lattice: bool = False
    tjunctions: np.ndarray | None = None


def closed_scenes(folder) -> list:
    from trail import scene

    out = []
    for path in sorted(pathlib.Path(folder).glob("*")):
        if path.suffix.lower() not in (".stl", ".ply", ".obj", ".off"):
            continue
        v, f = scene.load(path)
        f = np.asarray(f, np.int64)
        if hc.edge_balance(f)[0].size == 0:
            out.append(Mesh(path.name.split(".")[0], np.asarray(v, np.float64), f))
        else:
            print(f"skipping {path.name}: not closed", flush=True)
    return out


def cad_meshes(n: int, seed: int) -> list:
    out = []
    for i in range(n):
        cells = CAD_CELLS[i % len(CAD_CELLS)]
        skew = i % 2 == 1 and cells[0] <= 2 and cells[2] <= 2
        m = hc.cad_mesh(seed + i, cells=cells, tjunctions=8, overlaps=1, duplicates=1, zero_area=1,
                        skew=skew)
        out.append(Mesh(f"cad-{seed + i}", m.vertices, m.faces, lattice=True, tjunctions=m.tjunctions))
    return out


def rays_for(mesh: Mesh, v, n, origins, seed, directions: float = 0.0) -> hc.Rays:
    m = int(round(n * directions))
    extra = [hc.direction_rays(v, mesh.faces, m, seed=seed + 2, origins=origins)] if m else []
    n -= m
    if mesh.tjunctions is None or not mesh.tjunctions.size:
        return hc.concat(hc.inside_rays(v, mesh.faces, n, seed=seed, origins=origins), *extra)
    return hc.concat(hc.tjunction_rays(v, mesh.tjunctions, n - n // 2, seed=seed, origins=origins),
                     hc.inside_rays(v, mesh.faces, n // 2, seed=seed + 1, origins=origins), *extra)


class Trail:
    """trail.closest_hit over fixed-size batches; BVHs padded into power-of-two buckets (same
    answers, :func:`trail.bvh.pad`) so that meshes of one bucket share one compile."""

    def __init__(self, args):
        self.args = args

    def build(self, v, f):
        import trail
        from trail.bvh import next_bucket, pad

        b = trail.build(v, f, width=self.args.width)
        return pad(b, nodes=next_bucket(b.num_nodes, minimum=256),
                   triangles=next_bucket(b.num_triangles, minimum=256))

    def trace(self, bvh, o, d):
        """(closest-hit prim int32 [n], all-hits count over [0, inf) int32 [n])."""
        import jax
        import trail

        n, batch = len(o), self.args.batch
        out = np.empty(n, np.int32)
        count = np.empty(n, np.int32)
        for s in range(0, n, batch):
            oo, dd = o[s:s + batch], d[s:s + batch]
            m = len(oo)
            if m < batch:  # pad with copies of the first ray: one shape per bucket
                oo = np.concatenate([oo, np.broadcast_to(oo[:1], (batch - m, 3))])
                dd = np.concatenate([dd, np.broadcast_to(dd[:1], (batch - m, 3))])
            h = trail.closest_hit(bvh, oo, dd, stack_size=self.args.stack_size)
            out[s:s + m] = np.asarray(jax.block_until_ready(h.prim))[:m]
            a = trail.all_hits(bvh, oo, dd, stack_size=self.args.stack_size)
            count[s:s + m] = np.asarray(jax.block_until_ready(a.n_hits))[:m]
        return out, count


def embree_prims(v32, f32, o, d):
    """Embree 4 through embreex, as a user calls it: robust scene, one mesh, run() = primIDs."""
    from embreex import mesh_construction, rtcore_scene

    scene = rtcore_scene.EmbreeScene(robust=True)
    mesh_construction.TriangleMesh(scene, v32, f32)
    return np.asarray(scene.run(o, d), np.int32)


def hunt(args) -> dict:
    meshes = closed_scenes(args.scenes) if args.scenes else []
    if args.meshes:
        keep = set(args.meshes.split(","))
        meshes = [m for m in meshes if m.name in keep]
    meshes += cad_meshes(args.cad, args.seed)
    placements = tuple(args.placements.split(",")) if args.placements else tuple(hc.PLACEMENTS)
    pairs = [(m, p) for m in meshes for p in placements]
    per = -(-args.rays // len(pairs))
    tr = Trail(args)
    rows = []
    print(f"{len(meshes)} meshes x {len(placements)} placements, {per} rays each", flush=True)
    for mi, (mesh, placement) in enumerate(pairs):
        row = dict(mesh=mesh.name, placement=placement, triangles=int(len(mesh.faces)))
        t0 = time.perf_counter()
        v = hc.place(mesh.vertices, placement, lattice=mesh.lattice)
        seed = args.seed * 1000 + mi
        try:
            origins = hc.interior_points(v, mesh.faces, args.pool, seed=seed, margin=args.margin,
                                         max_rounds=args.max_rounds)
        except ValueError as e:  # a mesh quantised flat by its placement has no inside left
            row.update(rays=0, note=str(e).split(":")[0])
            rows.append(row)
            print(f"{mesh.name:12s} {placement:11s} no interior points ({e})", flush=True)
            continue
        r = rays_for(mesh, v, per, origins, seed, args.directions)
        row["prepare_s"] = time.perf_counter() - t0
        print(f"{mesh.name:12s} {placement:11s} {len(origins)} origins in {row['prepare_s']:.1f} s", flush=True)
        o = r.origins.astype(np.float32)
        d = r.directions.astype(np.float32)
        bvh = tr.build(v, mesh.faces)
        t0 = time.perf_counter()
        got, count = tr.trace(bvh, o, d)
        double = (count % 2 == 0) & (count > 0)
        row["trail_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        emb = embree_prims(v.astype(np.float32), mesh.faces.astype(np.int32), o, d)
        row["embree_s"] = time.perf_counter() - t0
        kinds = sorted(set(int(k) for k in r.kind))
        row.update(rays=len(r), trail_misses=int((got < 0).sum()), embree_misses=int((emb < 0).sum()),
                   trail_double=int(double.sum()), all_hits_misses=int((count == 0).sum()),
                   by_kind={hc.KINDS[k]: dict(rays=int((r.kind == k).sum()),
                                              trail=int(((got < 0) & (r.kind == k)).sum()),
                                              trail_double=int((double & (r.kind == k)).sum()),
                                              embree=int(((emb < 0) & (r.kind == k)).sum()))
                            for k in kinds})
        for key, bad in (("trail_missed", np.flatnonzero(got < 0)), ("trail_doubled", np.flatnonzero(double))):
            if bad.size:  # keep the first few for a repro
                row[key] = [dict(kind=hc.KINDS[r.kind[i]], hits=int(count[i]),
                                 origin=[float(x).hex() for x in o[i]],
                                 direction=[float(x).hex() for x in d[i]])
                            for i in bad[:8]]
        rows.append(row)
        if args.out:  # what is finished so far: a run that is stopped keeps it
            out = pathlib.Path(args.out)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(dict(args=vars(args), rows=rows, complete=False), indent=1))
        print(f"{mesh.name:12s} {placement:11s} {len(r):8d} rays: trail {row['trail_misses']:5d} "
              f"embree {row['embree_misses']:5d} misses, trail {row['trail_double']:5d} double hits "
              f"({row['trail_s']:.1f} s, {row['embree_s']:.2f} s)", flush=True)
    return dict(args=vars(args), rows=rows)


def pm(count, total):
    return 1e6 * count / total if total else float("nan")


def markdown(res) -> str:
    rows = [r for r in res["rows"] if r.get("rays")]
    lines = ["| mesh | placement | rays | trail misses | trail /M | trail double hits | Embree misses | Embree /M |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['mesh']} | {r['placement']} | {r['rays']:,} | {r['trail_misses']} | "
                     f"{pm(r['trail_misses'], r['rays']):.1f} | {r.get('trail_double', '-')} | "
                     f"{r['embree_misses']} | {pm(r['embree_misses'], r['rays']):.1f} |")
    n = sum(r["rays"] for r in rows)
    tm = sum(r["trail_misses"] for r in rows)
    td = sum(r.get("trail_double", 0) for r in rows)
    em = sum(r["embree_misses"] for r in rows)
    lines.append(f"| **all** | | **{n:,}** | **{tm}** | **{pm(tm, n):.2f}** | **{td}** | **{em}** | "
                 f"**{pm(em, n):.1f}** |")
    skipped = [r for r in res["rows"] if not r.get("rays")]
    if skipped:
        lines.append("")
        lines.append("No interior point at least the margin from the surface (the placement quantised "
                     "the mesh too coarsely): " + ", ".join(f"{r['mesh']}/{r['placement']}" for r in skipped))
    ts = sum(r.get("trail_s", 0) for r in rows)
    es = sum(r.get("embree_s", 0) for r in rows)
    lines.append("")
    lines.append(f"Time (wall clock, shared machine): trail R({res['args']['stack_size']}) "
                 f"{ts:.0f} s ({n / max(ts, 1e-9):,.0f} rays/s), Embree {es:.1f} s "
                 f"({n / max(es, 1e-9):,.0f} rays/s).")
    return "\n".join(lines)


def by_class(res) -> str:
    """Misses and double hits per ray kind (the direction classes of
    :func:`properties.hard_cases.direction_rays` first) and placement: each cell "misses + double
    hits" of trail, then the kind's rays and Embree's misses over every placement."""
    rows = [r for r in res["rows"] if r.get("rays")]
    places = list(dict.fromkeys(r["placement"] for r in rows))
    kinds = list(dict.fromkeys(k for r in rows for k in r.get("by_kind", {})))
    kinds = [k for k in kinds if k.startswith("dir-")] + [k for k in kinds if not k.startswith("dir-")]
    lines = ["| ray kind | " + " | ".join(places) + " | rays | trail misses | trail double | Embree misses |",
             "|---|" + "---:|" * (len(places) + 4)]
    for k in kinds:
        cells, n, tm, td, em = [], 0, 0, 0, 0
        for p in places:
            got = [r["by_kind"][k] for r in rows if r["placement"] == p and k in r.get("by_kind", {})]
            if not got:
                cells.append("-")
                continue
            m, d = sum(g["trail"] for g in got), sum(g.get("trail_double", 0) for g in got)
            cells.append(f"{m} + {d}")
            n += sum(g["rays"] for g in got)
            tm, td, em = tm + m, td + d, em + sum(g["embree"] for g in got)
        lines.append(f"| {k} | " + " | ".join(cells) + f" | {n:,} | {tm} | {td} | {em} |")
    lines.append("")
    lines.append("Cells: trail misses + trail double hits of that kind's rays at that placement, over every mesh.")
    return "\n".join(lines)


def pivot(res) -> str:
    """The table as mesh x placement: each cell "trail / Embree" miss counts of that cell's rays
    (the same number in every cell: the header says how many), then trail's double hits after
    a "+", "-" where the placement left no interior point; the last columns give each mesh's
    totals per million."""
    rows = res["rows"]
    meshes = list(dict.fromkeys(r["mesh"] for r in rows))
    places = list(dict.fromkeys(r["placement"] for r in rows))
    cell = {(r["mesh"], r["placement"]): r for r in rows}
    head = ("| mesh (triangles) | " + " | ".join(places) + " | rays | trail /M | double /M | Embree /M |")
    lines = [head, "|---|" + "---:|" * (len(places) + 4)]
    n_all = t_all = e_all = d_all = 0
    for m in meshes:
        got = [cell.get((m, p)) for p in places]
        ok = [g for g in got if g and g.get("rays")]
        n = sum(g["rays"] for g in ok)
        t = sum(g["trail_misses"] for g in ok)
        e = sum(g["embree_misses"] for g in ok)
        dd = sum(g.get("trail_double", 0) for g in ok)
        n_all, t_all, e_all, d_all = n_all + n, t_all + t, e_all + e, d_all + dd
        cells = [f"{g['trail_misses']} / {g['embree_misses']} + {g.get('trail_double', '-')}"
                 if g and g.get("rays") else "-" for g in got]
        tri = next(g["triangles"] for g in got if g)
        lines.append(f"| {m} ({tri:,}) | " + " | ".join(cells)
                     + f" | {n:,} | {pm(t, n):.1f} | {pm(dd, n):.1f} | {pm(e, n):.1f} |")
    lines.append(f"| **all** | " + " | ".join("" for _ in places)
                 + f" | **{n_all:,}** | **{pm(t_all, n_all):.2f}** ({t_all}) | "
                 f"**{pm(d_all, n_all):.2f}** ({d_all}) | **{pm(e_all, n_all):.1f}** ({e_all}) |")
    lines.append("")
    sizes = sorted({r["rays"] for r in rows if r.get("rays")})
    lines.append("Cells: trail misses / Embree misses + trail double hits, of "
                 + " or ".join(f"{x:,}" for x in sizes) + " rays each.")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rays", type=int, default=10_000_000, help="rays in all (default 10^7)")
    p.add_argument("--scenes", default=str(SHARED), help="folder of meshes; '' for none")
    p.add_argument("--meshes", default="", help="only these scene names (comma separated)")
    p.add_argument("--cad", type=int, default=4, help="generated CAD-like meshes (default 4)")
    p.add_argument("--placements", default="", help="comma separated (default every PLACEMENTS)")
    p.add_argument("--pool", type=int, default=256, help="interior origins per mesh and placement")
    p.add_argument("--max-rounds", type=int, default=6, help="rounds of interior candidates before "
                   "a placement counts as having no inside left")
    p.add_argument("--margin", type=float, default=1e-3, help="origin distance from the surface, "
                   "in bounding-box diagonals")
    p.add_argument("--directions", type=float, default=0.4,
                   help="this fraction of each pair's rays from the direction classes "
                        "(properties.hard_cases.direction_rays: +0, -0, subnormal and tiny components, "
                        "axis rays, origins sharing the target's coordinate; default 0.4; 0: as before "
                        "issue 28)")
    p.add_argument("--width", type=int, default=4)
    p.add_argument("--stack-size", type=int, default=5)
    p.add_argument("--batch", type=int, default=8192)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/crack_hunt.json")
    p.add_argument("--markdown", action="store_true", help="print the table from --out (no tracing)")
    args = p.parse_args(argv)
    out = pathlib.Path(args.out)
    if args.markdown:  # --out may name several runs (comma separated): one table of all rows
        runs = [json.loads(pathlib.Path(x).read_text()) for x in args.out.split(",")]
        res = dict(args=runs[0]["args"], rows=[r for run in runs for r in run["rows"]])
        print(pivot(res) + "\n\n" + by_class(res) + "\n\n" + markdown(res))
        return 0
    t0 = time.perf_counter()
    res = hunt(args)
    res["seconds"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    table = pivot(res) + "\n\n" + by_class(res) + "\n\n" + markdown(res)
    out.with_suffix(".md").write_text(table + "\n")
    print(table)
    total = sum(r.get("trail_misses", 0) + r.get("trail_double", 0) for r in res["rows"])
    return 1 if total else 0


if __name__ == "__main__":
    raise SystemExit(main())
