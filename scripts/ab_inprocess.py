"""Before/after in one process: the watertight leaf test, the triangle test alone and R(5)
closest-hit and all-hits traversals of bunny rays, for this tree and one or more other source
trees of trail, each loaded as its own package and timed interleaved (A, B, A, B, ...), the
best of ``--rounds`` in process CPU time. On a shared machine this resolves a few percent where
separate processes (scripts/ab_speed.py) do not; the parts are those of scripts/step_profile.py.

    mkdir -p out/before && git archive <commit> | tar -x -C out/before
    PYTHONPATH=$PWD python scripts/ab_inprocess.py out/before --rounds 40

    PYTHONPATH=$PWD python scripts/ab_inprocess.py out/before --mesh room --traversals-only \
        --kinds camera,diffuse --rounds 10        # the 1M-triangle room, seen from inside

Prints ns per lane (parts: 1024 camera rays, ITER iterations in one jitted loop) or per ray
(traversals: ``--rays`` rays, default 65,536), and each tree's ratio to the first one given
(best against best), with the spread of the per-round ratios (median [min, max] of each round's
time over the first tree's in the same round); and whether the traversals return the same bits
(t, prim and, for all hits, n_hits) as this tree.
"""
import argparse
import importlib
import pathlib
import shutil
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

ITER = 200
LANES = 1024


def load(trees):
    """{label: trail package}: this tree's ``trail`` as "this", each other tree's as a copy
    named trail_<i> (its modules import each other relatively)."""
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="ab-inprocess-"))
    sys.path.insert(0, str(tmp))
    out = {}
    for i, tree in enumerate(trees):
        shutil.copytree(pathlib.Path(tree) / "trail", tmp / f"trail_{i}")
        out[str(tree)] = importlib.import_module(f"trail_{i}")
    out["this"] = importlib.import_module("trail")
    return out


def parts(P, v, f, o, d, a):
    """{name: (call, count)} for one package."""
    bvh = P.build(v, f, width=6)
    out = {} if a.traversals_only else micro_parts(P, bvh, o, d)
    from properties import bench

    for kind in a.kinds.split(","):
        rs = bench.make_rays(v, f, kind, a.rays, scene=a.mesh)
        oo, dd = jnp.asarray(rs.origins, jnp.float32), jnp.asarray(rs.directions, jnp.float32)
        out[f"{kind} closest R(5)"] = (lambda oo=oo, dd=dd: jax.block_until_ready(
            P.closest_hit(bvh, oo, dd, stack_size=5)), len(oo))
        if a.compressed:  # lever: the 8-bit child boxes of trail.compress, same rays
            cb = P.compress(bvh)
            out[f"{kind} closest R(5) compressed"] = (lambda oo=oo, dd=dd, cb=cb: jax.block_until_ready(
                P.closest_hit(cb, oo, dd, stack_size=5)), len(oo))
        if a.all_hits:
            out[f"{kind} all R(5)"] = (lambda oo=oo, dd=dd: jax.block_until_ready(
                P.all_hits(bvh, oo, dd, stack_size=5)), len(oo))
    return out


def micro_parts(P, bvh, o, d):
    """The leaf visit and the triangle test alone, in jitted loops of ITER iterations."""
    I, visit = P.intersect, P.visit
    rays = jax.vmap(I.make_ray)(o, d, jnp.zeros(LANES), jnp.full(LANES, jnp.inf))
    rng = np.random.default_rng(0)
    ml = bvh.max_leaf
    rows = jnp.asarray(rng.integers(0, bvh.tri.shape[0] - ml, LANES), jnp.int32)
    li = np.argwhere(np.asarray(bvh.kind) == P.bvh.LEAF)
    pick = li[rng.integers(0, len(li), LANES)]
    leafref = jnp.asarray(visit.leaf_ref(np.asarray(bvh.index)[pick[:, 0], pick[:, 1]],
                                         np.asarray(bvh.count)[pick[:, 0], pick[:, 1]]), jnp.int32)
    q0 = jax.vmap(lambda r: visit.Query(I.no_hit(jnp.float32), jnp.asarray(0, jnp.int32)))(rays)

    import inspect

    if "tab" in inspect.signature(visit.visit_leaf).parameters:  # visit_leaf(tab, max_leaf, ...)
        tab = visit.tables(bvh)
        head = (tab, bvh.max_leaf)
    else:  # the older visit_leaf(bvh, ...)
        head = (bvh,)

    def leaf(c):
        q, _ = jax.vmap(lambda r, ref, q: visit.visit_leaf(*head, r, ref, q, jnp.inf, True, "watertight",
                                                           "closest"))(rays, c[0], c[1])
        return jnp.roll(c[0], 1), q

    def test(c):
        r, acc = c
        out = jax.vmap(lambda ray, t: I.triangles(ray, t, "watertight"))(rays, bvh.tri[r[:, None] + jnp.arange(ml)])
        return (r + 7) % (bvh.tri.shape[0] - ml), acc + sum(jnp.sum(x.reshape(LANES, -1), axis=1) for x in out)

    out = {}
    for name, body, init in (("visit_leaf watertight", leaf, (leafref, q0)), ("triangle test", test, (rows, jnp.zeros(LANES)))):
        loop = jax.jit(lambda c, body=body: jax.lax.fori_loop(0, ITER, lambda i, c: body(c), c))
        out[name] = (lambda loop=loop, init=init: jax.block_until_ready(loop(init)), ITER * LANES)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("trees", nargs="+", help="other source trees (folders holding trail/)")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--mesh", default="bunny", help="embedded or built scene (room), or a file")
    ap.add_argument("--rays", type=int, default=65536, help="rays per traversal")
    ap.add_argument("--kinds", default="camera,diffuse", help="ray kinds of the traversals")
    ap.add_argument("--traversals-only", action="store_true", help="skip the leaf and triangle parts")
    ap.add_argument("--no-all-hits", dest="all_hits", action="store_false", help="skip all_hits")
    ap.add_argument("--compressed", action="store_true",
                    help="also R(5) over trail.compress's boxes, and its per-round ratio to R(5)")
    a = ap.parse_args()
    pk = load(a.trees)
    from properties import rays as trays

    v, f = pk["this"].load(a.mesh)
    o, d = (jnp.asarray(x, jnp.float32) for x in trays.camera_rays(v, LANES, seed=0))
    calls = {label: parts(P, v, f, o, d, a) for label, P in pk.items()}
    names = list(calls["this"])
    results = {}
    for label in calls:  # compile, and the answers for the bit check
        for name in names:
            results[(label, name)] = calls[label][name][0]()
    best = {(label, name): np.inf for label in calls for name in names}
    rounds = {(label, name): [] for label in calls for name in names}
    for _ in range(a.rounds):
        for name in names:
            for label in calls:
                t0 = time.process_time()
                calls[label][name][0]()
                dt = time.process_time() - t0
                rounds[(label, name)].append(dt)
                best[(label, name)] = min(best[(label, name)], dt)
    first = str(a.trees[0])
    labels = list(calls)
    print("| part | " + " | ".join(labels) + " |\n|---|" + "---:|" * len(labels))
    for name in names:
        n = calls["this"][name][1]
        def spread(lb):
            r = np.asarray(rounds[(lb, name)]) / np.asarray(rounds[(first, name)])
            return f"; rounds {np.median(r):.3f} [{r.min():.3f}, {r.max():.3f}]" if lb != first else ""

        cells = [f"{best[(lb, name)] / n * 1e9:.1f} ns ({best[(lb, name)] / best[(first, name)]:.3f}{spread(lb)})"
                 for lb in labels]
        print(f"| {name} | " + " | ".join(cells) + " |")
    for name in (x for x in names if x.endswith(" compressed")):
        plain = name[:-len(" compressed")]
        for label in labels:
            r = np.asarray(rounds[(label, name)]) / np.asarray(rounds[(label, plain)])
            print(f"{name} / {plain}, {label}: best {best[(label, name)] / best[(label, plain)]:.3f}, "
                  f"rounds {np.median(r):.3f} [{r.min():.3f}, {r.max():.3f}]")
    for name in (x for x in names if "R(5)" in x and not x.endswith(" compressed")):
        mine = results[("this", name)]
        for label in labels[:-1]:
            other = results[(label, name)]
            fields = ("t", "prim") + (("n_hits",) if mine.n_hits is not None else ())
            same = all(np.array_equal(np.asarray(getattr(mine, k)), np.asarray(getattr(other, k))) for k in fields)
            print(f"{name}: {label} {'same bits' if same else 'DIFFERENT bits'} as this tree")


if __name__ == "__main__":
    main()
