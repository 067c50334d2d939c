"""Lanes: how many rays advance together, and how finished lanes get new rays.

A traversal is written for one ray as a :class:`Kernel` (``init``, ``step``, ``running``,
``finish``). Two drivers run it, over the *same* step function, so they return the same bits:

- :func:`run_one` loops one ray to the end (``while_loop``); under ``vmap`` the rays of a call
  advance in lockstep and the loop runs until the slowest one is done: every lane pays for the
  maximum number of steps in its call.
- :func:`run_pool` keeps ``lanes`` rays in flight over a queue of many more (persistent lanes,
  as in GPU ray tracers since Aila and Laine 2009). After every step the finished lanes write
  their result and take the next waiting rays, so iterations track the *mean* number of steps,
  not the maximum. The cost per iteration is the step of every lane plus ``lanes`` gathers of
  new rays and one scatter of ``lanes`` results (only finished lanes write; the others' writes
  are dropped out of bounds): no per-lane scatter into anything but the output arrays.

This is where the short stack pays off under vmap: every lane carries its whole state through
every iteration, and R(k)'s state is a few words where F's is a full stack.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp


class Kernel(NamedTuple):
    """One-ray traversal: ``init(ray) -> state``; ``step(ray, state) -> state``;
    ``running(state) -> bool[]``; ``finish(state) -> result`` (a pytree). ``alike`` (optional):
    ``alike(ray) -> bool[]``, rays whose results are all the same (the traversals: rays that
    enter no child of the root); :func:`run_pool` traces one of them and copies its result."""

    init: Callable
    step: Callable
    running: Callable
    finish: Callable
    alike: Optional[Callable] = None


MIN_PACK = 256
"""Under vmap over fewer lanes than this, :func:`only_where` with a ``bucket`` is a plain
select: packing pays only where a pool is large enough (persistent lanes run 1024 on a CPU)."""


def keep(x, one, *, small: bool = False):
    """x, computed once and stored, for the traversal's later steps to read (the same bits).

    XLA's CPU backend makes each array a traversal step produces its own loop, and copies into
    every such loop the elementwise computation it needs (it has no multi-output fusion): a
    node's slab tests, read by the child order, the entered child and every pushed entry, were
    computed again in each of them. A floating-point division is the one elementwise operation
    it never copies, so dividing by ``one`` (:attr:`trail.intersect.Ray.one`, 1.0 at run time: x / 1 = x,
    exactly) makes x a loop of its own whose result the others read. Booleans, and integers
    known to be ``small`` (|x| < 2^24, as slot ranks and levels), go through the ray's float
    dtype and back; other 32-bit integers as their two 16-bit halves. Exact in every case."""
    if x.dtype == jnp.bool_:
        return keep(x.astype(jnp.int32), one, small=True) > 0
    if jnp.issubdtype(x.dtype, jnp.integer):
        if small:
            return (x.astype(one.dtype) / one).astype(x.dtype)
        u = jax.lax.bitcast_convert_type(x, jnp.uint32) if x.dtype == jnp.int32 else x.astype(jnp.uint32)
        hi = keep((u >> 16).astype(jnp.int32), one, small=True).astype(jnp.uint32)
        lo = keep((u & 0xFFFF).astype(jnp.int32), one, small=True).astype(jnp.uint32)
        u = (hi << 16) | lo
        return jax.lax.bitcast_convert_type(u, jnp.int32) if x.dtype == jnp.int32 else u.astype(x.dtype)
    return x / one.astype(x.dtype)


def only_where(fn: Callable, skip: Callable, need, *args, bucket: Optional[float] = 1 / 8):
    """``fn(*args)`` where ``need`` holds, ``skip(*args)`` elsewhere, paying for ``fn`` only on
    the lanes that need it.

    Written for one lane (``need`` a bool[], ``args`` one lane's pytrees); ``fn`` and ``skip``
    must return pytrees of the same structure, shapes and dtypes. For one lane it is a
    ``lax.cond``. Under ``vmap`` (persistent lanes, lockstep calls), where a ``cond`` would
    become a select that computes ``fn`` for every lane:

    - ``bucket`` a fraction: the lanes that need ``fn`` are packed, in lane order, into batches
      of ``bucket`` times the lanes, and ``fn`` runs once per batch (a loop of
      ceil(needing lanes / batch) passes; none when no lane needs it); each answer is written
      back to its lane. One compiled copy of ``fn``, at the batch's size. Under vmap over fewer
      than :data:`MIN_PACK` lanes it is the plain select.
    - ``bucket=None``: none or all, a pool-level cond: ``fn`` runs on every lane if any lane
      needs it, else not at all (for rare work, such as the exact edge functions).

    Every lane's answer is exactly ``fn``'s or ``skip``'s for that lane, so the results are the
    same bits as the select; only the work differs."""

    @jax.custom_batching.custom_vmap
    def run(need, args):
        return jax.lax.cond(need, lambda a: fn(*a), lambda a: skip(*a), args)

    @run.def_vmap
    def _rule(axis_size, in_batched, need, args):
        need_b, args_b = in_batched
        axes = jax.tree_util.tree_map(lambda b: 0 if b else None, args_b)
        vfn = jax.vmap(lambda a: fn(*a), in_axes=(axes,))
        vskip = jax.vmap(lambda a: skip(*a), in_axes=(axes,))
        batched = lambda out: jax.tree_util.tree_map(lambda _: True, out)  # noqa: E731
        if not need_b:  # one decision for every lane
            out = jax.lax.cond(need, vfn, vskip, args)
            return out, batched(out)
        n = axis_size
        base = vskip(args)

        def selected(args):
            res = vfn(args)
            return jax.tree_util.tree_map(
                lambda r, b0: jnp.where(need.reshape((n,) + (1,) * (r.ndim - 1)), r, b0), res, base)

        if bucket is None:
            out = jax.lax.cond(jnp.any(need), selected, lambda args: base, args)
            return out, batched(out)
        m = max(1, int(n * bucket))
        if n < MIN_PACK or m >= n:  # a small call: the select (packing would not save work)
            out = selected(args)
            return out, batched(out)
        count = jnp.sum(need, dtype=jnp.int32)
        pos = jnp.cumsum(need, dtype=jnp.int32) - 1  # a needing lane's place among them

        def one_batch(j, out):
            # lane ids of the needing lanes of batch j, in order, padded with n (out of range)
            at = jnp.where(need & (pos >= j * m) & (pos < (j + 1) * m), pos - j * m, m)
            lane = jnp.full((m,), n, jnp.int32).at[at].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
            sub = jax.tree_util.tree_map(lambda x, b: x[jnp.minimum(lane, n - 1)] if b else x,
                                         args, args_b)
            res = vfn(sub)
            # each answer written to its lane (padding slots dropped), so fn's answers are
            # computed once each, at the batch's size (a gather by lane would be fused with fn
            # and evaluate it once per lane)
            return jax.tree_util.tree_map(lambda o, r: o.at[lane].set(r, mode="drop"), out, res)

        out = jax.lax.fori_loop(0, (count + m - 1) // m, one_batch, base)
        return out, batched(out)

    return run(need, args)


def run_one(kernel: Kernel, ray):
    """Trace one ray to the end."""
    s = jax.lax.while_loop(kernel.running, lambda s: kernel.step(ray, s), kernel.init(ray))
    return kernel.finish(s)


def _where(c, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c.reshape(c.shape + (1,) * (x.ndim - 1)), x, y), a, b)


ALIKE_CHUNK = 4096
"""Rays per chunk of :func:`run_pool`'s test for alike rays (a bound on its temporaries)."""


def run_pool(kernel: Kernel, make_ray: Callable, rays, lanes: int):
    """Trace every ray of ``rays`` (a pytree of arrays with leading dimension R; ``make_ray``
    maps one ray's leaves to the kernel's ray) with ``lanes`` rays in flight. Returns the
    results of ``kernel.finish`` stacked over the R rays, in input order.

    The rays are made once, before the loop (``make_ray`` over all R: the ray's fields are
    kept, about 80 bytes per float32 ray, so a refill is a gather). Rays that ``kernel.alike``
    marks (camera rays that miss the scene's root boxes: most of a camera's rays) are not run
    one lane-step each: the first of them is traced and its result copied to the others. Each
    iteration: step every busy lane; write the results of the lanes that just finished; give
    every free lane the next waiting ray (its initial state: a ray that is done at once, e.g. an
    invalid one, is written at the next iteration). Ends when no lane is busy and no ray
    waits."""
    n = jax.tree_util.tree_leaves(rays)[0].shape[0]
    lanes = max(1, min(int(lanes), n))
    vstep = jax.vmap(kernel.step)
    vinit = jax.vmap(kernel.init)
    vrun = jax.vmap(kernel.running)
    vfinish = jax.vmap(kernel.finish)
    made = jax.vmap(make_ray)(*rays)
    # a run-time 1.0 for keep (the rays' own)
    one = jnp.max(made.one) if hasattr(made, "one") else None
    kept = (lambda x: keep(x, one)) if one is not None else (lambda x: x)

    if kernel.alike is not None:  # the queue: the rays to trace, then one of the alike ones
        alike = jax.lax.map(kernel.alike, made, batch_size=ALIKE_CHUNK)  # vmapped per chunk
        work = ~alike
        n_work = jnp.sum(work, dtype=jnp.int32)
        first = jnp.argmax(alike).astype(jnp.int32)  # the alike ray that is traced
        queue = jnp.zeros((n,), jnp.int32).at[jnp.where(work, jnp.cumsum(work, dtype=jnp.int32) - 1, n)].set(
            jnp.arange(n, dtype=jnp.int32), mode="drop")
        queue = queue.at[n_work].set(first, mode="drop")
        n_queue = n_work + jnp.any(alike).astype(jnp.int32)
    else:
        queue, n_queue = jnp.arange(n, dtype=jnp.int32), jnp.asarray(n, jnp.int32)

    def gather(idx):  # the rays at queue places idx (clipped; places past the queue are idle)
        ray_ids = queue[jnp.clip(idx, 0, n - 1)]
        return jax.tree_util.tree_map(lambda x: x[ray_ids], made)

    idx0 = jnp.arange(lanes, dtype=jnp.int32)
    ray0 = gather(idx0)
    s0 = vinit(ray0)
    out_shape = jax.eval_shape(vfinish, s0)
    out0 = jax.tree_util.tree_map(lambda a: jnp.zeros((n,) + a.shape[1:], a.dtype), out_shape)

    def cond(c):
        idx = c[0]
        return jnp.any(idx < n_queue)

    def body(c):
        idx, ray, s, nxt, out = c
        live = idx < n_queue
        busy = kept(vrun(s) & live)  # read by every state field's select
        s = _where(busy, vstep(ray, s), s)
        done = kept(~vrun(s) & live)
        # the finished lanes write their results; the others write out of bounds (dropped)
        at = jnp.where(done, queue[jnp.clip(idx, 0, n - 1)], n)
        res = vfinish(s)
        out = jax.tree_util.tree_map(lambda o, r: o.at[at].set(r, mode="drop"), out, res)
        # free lanes (just finished, or idle since the queue ran dry) take the next rays
        free = done | ~live
        new_idx = nxt + jnp.cumsum(free, dtype=jnp.int32) - 1
        new_idx = jnp.where(free, jnp.minimum(new_idx, n_queue), idx)
        nxt = nxt + jnp.sum(free, dtype=jnp.int32)
        new_ray = gather(new_idx)
        ray = _where(free, new_ray, ray)
        s = _where(free, vinit(new_ray), s)
        return jnp.minimum(new_idx, n_queue), ray, s, nxt, out

    c = (idx0, ray0, s0, jnp.asarray(lanes, jnp.int32), out0)
    out = jax.lax.while_loop(cond, body, c)[-1]
    if kernel.alike is not None:
        out = jax.tree_util.tree_map(lambda o: _where(alike, jnp.broadcast_to(o[first], o.shape), o), out)
    return out
