"""Every public way to differentiate a hit, against one reference: the gradient of a loss over
hit.t with respect to the ray origins (eager jax.grad of trail.closest_hit, R(5)).

    python scripts/derivative_modes.py              # bunny, width 6, 64 camera rays

Each row: one entry point or transformation (jit, vmap, jacfwd/jacrev, hessian, lanes=0,
compressed BVH, shard_rays, any_hit, all_hits, F, brute force, Moller-Trumbore, culling,
float64, invalid rays, stats/record tangents), whether its gradient has the reference's bits
(or what it is compared with instead), and whether anything is NaN. Every traversal is a new
compile (a few seconds each); the suite checks the cheap ones (tests/test_derivatives.py), this
script all of them.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import trail
from properties.bench import make_rays


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", default="bunny")
    ap.add_argument("--rays", type=int, default=64)
    a = ap.parse_args()
    v, f = trail.load(a.mesh)
    bvh = trail.build(v, f, width=6)
    rs = make_rays(v, f, "camera", a.rays)
    o, d = jnp.asarray(rs.origins, jnp.float32), jnp.asarray(rs.directions, jnp.float32)

    def loss_of(fn):
        def loss(o, d):
            h = fn(o, d)
            return jnp.sum(jnp.where(h.prim >= 0, h.t, 0.0))
        return loss

    def one_ray(fn):  # the same loss, one ray at a time (for vmap)
        def loss(o, d):
            h = fn(o, d)
            return jnp.where(h.prim >= 0, h.t, 0.0)
        return loss

    r5 = lambda o, d: trail.closest_hit(bvh, o, d, stack_size=5)  # noqa: E731
    ref = np.asarray(jax.grad(loss_of(r5))(o, d))
    hits = int(np.sum(np.asarray(r5(o, d).prim) >= 0))
    mesh = jax.make_mesh((jax.device_count(),), ("rays",))
    sharded = trail.shard_rays(trail.closest_hit, mesh)
    cb = trail.compress(bvh)
    rows = []

    def row(name, got, compare=True, note=""):
        got = np.asarray(got)
        same = np.array_equal(got.view(np.uint32), ref.view(np.uint32)) if compare else None
        rows.append((name, "yes" if same else ("no" if same is not None else "-"),
                     "yes" if np.isnan(got).any() else "no", note))

    row("eager grad, R(5) (the reference)", ref)
    row("jit(grad)", jax.jit(jax.grad(loss_of(r5)))(o, d))
    row("vmap(grad) over rays", jax.vmap(jax.grad(one_ray(r5)))(o, d))
    row("jit(vmap(grad))", jax.jit(jax.vmap(jax.grad(one_ray(r5))))(o, d))
    jf = jax.jacfwd(lambda o: r5(o, d).t)(o)
    jr = jax.jacrev(lambda o: r5(o, d).t)(o)
    row("jacfwd (diagonal blocks)", jnp.einsum("iij->ij", jf), note="a hit's t depends on its own ray only")
    row("jacrev (diagonal blocks)", jnp.einsum("iij->ij", jr), note=f"jacfwd == jacrev: {bool(np.array_equal(jf, jr))}")
    row("jvp (one-hot tangents)", jnp.stack([jax.jvp(lambda o: r5(o, d).t, (o,), (jnp.zeros_like(o).at[:, k].set(1),))[1]
                                             for k in range(3)], axis=-1))
    row("lanes=0", jax.grad(loss_of(lambda o, d: trail.closest_hit(bvh, o, d, lanes=0)))(o, d))
    row("R(0)", jax.grad(loss_of(lambda o, d: trail.closest_hit(bvh, o, d, stack_size=0)))(o, d))
    row("cull='distance'", jax.grad(loss_of(lambda o, d: trail.closest_hit(bvh, o, d, cull="distance")))(o, d))
    row("closest_hit_full_stack (F)", jax.grad(loss_of(lambda o, d: trail.closest_hit_full_stack(bvh, o, d)))(o, d))
    row("closest_hit_brute_force", jax.grad(loss_of(lambda o, d: trail.closest_hit_brute_force(bvh, o, d)))(o, d))
    row("compressed BVH", jax.grad(loss_of(lambda o, d: trail.closest_hit(cb, o, d)))(o, d))
    row("shard_rays", jax.grad(loss_of(lambda o, d: sharded(bvh, o, d)))(o, d), note=f"{jax.device_count()} device(s)")
    row("any_hit", jax.grad(loss_of(lambda o, d: trail.any_hit(bvh, o, d)))(o, d), compare=False,
        note="the hit it reports (the first leaf's closest), not always the closest")
    row("all_hits", jax.grad(loss_of(lambda o, d: trail.all_hits(bvh, o, d)))(o, d), note="t/prim: the closest")
    row("moller-trumbore", jax.grad(loss_of(lambda o, d: trail.closest_hit(bvh, o, d, intersector="moller-trumbore")))(o, d),
        note="dt/do = -n/(n.d) does not read t, u, v")
    with jax.enable_x64(True):
        b64 = trail.build(v.astype(np.float64), f, width=6, dtype=np.float64)
        g64 = np.asarray(jax.grad(loss_of(lambda o, d: trail.closest_hit(b64, o, d)))(
            o.astype(np.float64), d.astype(np.float64)))
    rows.append(("float64 BVH and rays", "-", "yes" if np.isnan(g64).any() else "no",
                 f"max |float64 - float32| = {np.abs(g64 - ref).max():.1e} (|grad| up to {np.abs(ref).max():.1f})"))
    bad_o = o.at[0].set(jnp.nan).at[1].set(jnp.inf)
    bad_d = d.at[2].set(0.0)
    gi = jax.grad(loss_of(r5), argnums=(0, 1))(bad_o, bad_d)
    zero = all(np.all(np.asarray(g)[:3] == 0) for g in gi)
    rows.append(("invalid rays (NaN, inf origin; zero direction)", "-",
                 "yes" if any(np.isnan(np.asarray(g)).any() for g in gi) else "no", f"their gradients zero: {zero}"))
    _, tan = jax.jvp(lambda o: trail.closest_hit(bvh, o, d, stats=True, record=4), (o,), (jnp.ones_like(o),))
    dtypes = {"float0" if x.dtype == jax.dtypes.float0 else str(x.dtype)
              for x in jax.tree_util.tree_leaves((tan.prim, tan.stats, tan.record))}
    rows.append(("stats=True, record=4: tangents of prim, stats, record", "-", "no", f"dtypes {sorted(dtypes)}"))
    i = int(np.flatnonzero(np.asarray(r5(o, d).prim) >= 0)[0])  # a ray that hits
    h = np.asarray(jax.hessian(lambda dd: trail.closest_hit(bvh, o[i], dd).t)(d[i]))
    rows.append(("hessian in the direction (one hitting ray)", "-", "yes" if np.isnan(h).any() else "no",
                 f"symmetric: {bool(np.allclose(h, h.T))}, nonzero: {bool(np.any(h != 0))}"))

    print(f"{a.mesh}, width 6, {a.rays} camera rays ({hits} hit); reference: eager jax.grad of "
          f"sum(t over hits) in the origins, closest_hit R(5)\n")
    print("| mode | same bits as the reference | NaN | note |\n|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
