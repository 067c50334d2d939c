"""Where a lane-step's time goes: the parts of one R(k) step, each timed alone on a batch of
lanes (vmapped, as the persistent lanes run them), in ns per lane, XLA CPU; then a census of
the compiled pool loop: how many loops (fusions) XLA makes of one iteration and how many
elementwise operations each lane costs in them.

    python scripts/step_profile.py bunny --lanes 2048
    python scripts/step_profile.py room          # the 1M-triangle room, its rays from inside

Each part runs ITER times inside one jitted fori_loop whose inputs change every iteration (so
that XLA cannot hoist the work out of the loop); the best of 5 calls, in process CPU time, is
divided by ITER * lanes. Inputs: camera rays; random interior nodes and random leaves of the
BVH. "ops per lane" counts the HLO operations of every fusion in the loop body (bitcasts,
broadcasts and constants not counted) times its elements, over the lanes: a measure of the
work XLA was left with (duplicated computation shows up here), not of time.
"""
import argparse
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

import trail
from trail import api, buckets, restart, visit
from trail import intersect as I
from trail.bvh import LEAF
from properties import bench

ITER = 200


def time_loop(body, init, lanes, repeats=5):
    """ns per lane and iteration: ``body`` run ITER times in one jitted fori_loop from
    ``init``, the best of ``repeats`` calls after a first (compiling) one, in process CPU time."""
    f = jax.jit(lambda c: jax.lax.fori_loop(0, ITER, lambda i, c: body(c), c))
    jax.block_until_ready(f(init))
    best = 1e9
    for _ in range(repeats):
        t0 = time.process_time()
        jax.block_until_ready(f(init))
        best = min(best, time.process_time() - t0)
    return best / ITER / lanes * 1e9


def census(hlo: str, computation: str, lanes: int):
    """(fusions, ops per lane) of one computation of an optimized HLO module's text."""
    comps, cur = {}, None
    for line in hlo.split("\n"):
        m = re.match(r"^(?:ENTRY )?%(\S+) \(.*\) -> .* \{$", line)
        if m:
            cur = m.group(1)
            comps[cur] = []
        elif line.startswith("}"):
            cur = None
        elif cur is not None:
            comps[cur].append(line)

    def elements(shape):
        total = 0
        for m in re.finditer(r"\w+\[([\d,]*)\]", shape):
            total += int(np.prod([int(d) for d in m.group(1).split(",") if d] or [1]))
        return max(total, 1)

    skip = re.compile(r" (parameter|constant|bitcast|broadcast|get-tuple-element|tuple)\(")
    n, ops = 0, 0.0
    for line in comps[computation]:
        m = re.search(r"%\S+ = (.+?) fusion\(.*calls=%([\w.\-]+)", line)
        if m and "scatter" not in line:  # the results' scatter: its shape is the output's
            n += 1
            ops += sum(1 for x in comps[m.group(2)] if "=" in x and not skip.search(x)) * elements(m.group(1))
    return n, ops / lanes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mesh", nargs="?", default="bunny")
    ap.add_argument("--width", type=int, default=6)
    ap.add_argument("--lanes", type=int, default=api.DEFAULT_LANES)
    ap.add_argument("-k", type=int, default=5, help="stack size")
    a = ap.parse_args()
    v, f = trail.load(a.mesh)
    bvh = buckets.bucket(trail.build(v, f, width=a.width))
    L = a.lanes
    cam = bench.make_rays(v, f, "camera", L, scene=a.mesh)  # room: from inside
    o, d = cam.origins, cam.directions
    rays = jax.vmap(I.make_ray)(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32),
                                jnp.zeros(L), jnp.full(L, jnp.inf))
    rng = np.random.default_rng(0)
    kind = np.asarray(bvh.kind)
    li = np.argwhere(kind == LEAF)
    pick = li[rng.integers(0, len(li), L)]
    leafref = jnp.asarray(visit.leaf_ref(np.asarray(bvh.index)[pick[:, 0], pick[:, 1]],
                                         np.asarray(bvh.count)[pick[:, 0], pick[:, 1]]), jnp.int32)
    nodes = jnp.asarray(rng.integers(0, int(np.max(np.nonzero(kind.any(axis=1))[0])) + 1, L), jnp.int32)
    m_nodes = int(bvh.num_nodes)
    print(f"{a.mesh}, width {a.width}, R({a.k}), {L} lanes, max leaf {bvh.max_leaf}: ns per lane "
          f"(process CPU time)\n")
    print("| part | ns per lane |\n|---|---:|")
    tab = visit.tables(bvh)

    def node(c):
        n, acc = c
        vv = jax.vmap(lambda r, nd, t: visit.visit_node(tab, r, nd, t))(rays, n, acc)
        return (n + 1 + vv.m + vv.rank[0]) % m_nodes, jnp.minimum(acc, vv.t_entry[0] + 1e30)
    print(f"| visit_node (gather, {a.width} slab tests, order) | "
          f"{time_loop(node, (nodes, jnp.full(L, jnp.inf)), L):.1f} |", flush=True)

    def leaf(c):
        r, acc = c
        best, n = jax.vmap(lambda ray, ref: visit.leaf_candidate(tab, ray, ref, jnp.inf, bvh.max_leaf,
                                                                 "watertight"))(rays, r)
        return jnp.roll(r, 1), acc + best.u + best.v + best.prim.astype(jnp.float32) + n
    print(f"| leaf_candidate, watertight, {bvh.max_leaf} triangles (every lane at a leaf) | "
          f"{time_loop(leaf, (leafref, jnp.zeros(L)), L):.1f} |", flush=True)

    kern = restart.kernel(bvh, capacity=a.k, cull="none", intersector="watertight", query="closest", record=0)
    s0 = jax.vmap(kern.init)(rays)
    for share in (0.0, 0.125, 0.5):
        at_leaf = (jnp.arange(L) % 1000) < int(share * 1000)
        s = (s0[0], jnp.where(at_leaf, leafref, nodes)) + s0[2:]

        def step(s):  # the same mix of node and leaf lanes every iteration
            return (s[0], jnp.roll(s[1], 1)) + jax.vmap(kern.step)(rays, s)[2:]
        print(f"| R({a.k}) step, {share:.3g} of the lanes at a leaf | {time_loop(step, s, L):.1f} |", flush=True)

    # the compiled pool: one iteration's fusions and ops per lane
    n_rays = 8 * L
    rs = bench.make_rays(v, f, "camera", n_rays, scene=a.mesh)
    args = (bvh, jnp.asarray(rs.origins, jnp.float32), jnp.asarray(rs.directions, jnp.float32),
            jnp.zeros(n_rays, jnp.float32), jnp.full(n_rays, jnp.inf, jnp.float32))
    hlo = api._trace.lower(*args, algorithm="restart", k=a.k, cull="none", intersector="watertight",
                           query="closest", stats=False, record=0, lanes=L).compile().as_text()
    loops = re.findall(r"condition=%(\S+?), body=%(\S+?)[,\s]", hlo)
    pool = loops[-1][1]  # the outermost loop: the pool's
    n, ops = census(hlo, pool, L)
    print(f"\n| compiled pool iteration | loops (fusions) | ops per lane |\n|---|---:|---:|")
    print(f"| the step, every lane | {n} | {ops:.0f} |")
    width = max(1, int(L * visit.LEAF_BATCH))
    for _, body in loops[:-1]:  # the leaf lanes' batches
        n, ops = census(hlo, body, width)
        print(f"| a batch of leaf lanes ({width} lanes) | {n} | {ops:.0f} per leaf lane |")
    print("\n| rays | R(k) iterations per ray | leaf share of iterations |\n|---|---:|---:|")
    for k in bench.KINDS:
        rs = bench.make_rays(v, f, k, 16384, scene=a.mesh)
        oo, dd = jnp.asarray(rs.origins, jnp.float32), jnp.asarray(rs.directions, jnp.float32)
        tm = None if rs.tmax is None else jnp.asarray(rs.tmax, jnp.float32)
        fn = trail.any_hit if k == "shadow" else trail.closest_hit
        st = fn(bvh, oo, dd, stack_size=a.k, tmax=tm, stats=True).stats
        it, lv = float(np.sum(st.iterations)), float(np.sum(st.leaves))
        print(f"| {k} | {it / len(oo):.2f} | {lv / it:.3f} |")


if __name__ == "__main__":
    main()
