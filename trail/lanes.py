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

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class Kernel(NamedTuple):
    """One-ray traversal: ``init(ray) -> state``; ``step(ray, state) -> state``;
    ``running(state) -> bool[]``; ``finish(state) -> result`` (a pytree)."""

    init: Callable
    step: Callable
    running: Callable
    finish: Callable


def run_one(kernel: Kernel, ray):
    """Trace one ray to the end."""
    s = jax.lax.while_loop(kernel.running, lambda s: kernel.step(ray, s), kernel.init(ray))
    return kernel.finish(s)


def _where(c, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c.reshape(c.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def run_pool(kernel: Kernel, make_ray: Callable, rays, lanes: int):
    """Trace every ray of ``rays`` (a pytree of arrays with leading dimension R; ``make_ray``
    maps one ray's leaves to the kernel's ray) with ``lanes`` rays in flight. Returns the
    results of ``kernel.finish`` stacked over the R rays, in input order.

    Each iteration: step every busy lane; write the results of the lanes that just finished;
    give every free lane the next waiting ray (its initial state: a ray that is done at once,
    e.g. an invalid one, is written at the next iteration). Ends when no lane is busy and no
    ray waits."""
    n = jax.tree_util.tree_leaves(rays)[0].shape[0]
    lanes = max(1, min(int(lanes), n))
    vstep = jax.vmap(kernel.step)
    vinit = jax.vmap(kernel.init)
    vrun = jax.vmap(kernel.running)
    vfinish = jax.vmap(kernel.finish)
    vray = jax.vmap(make_ray)

    def gather(idx):
        return vray(*jax.tree_util.tree_map(lambda x: x[jnp.clip(idx, 0, n - 1)], rays))

    idx0 = jnp.arange(lanes, dtype=jnp.int32)
    ray0 = gather(idx0)
    s0 = vinit(ray0)
    out_shape = jax.eval_shape(vfinish, s0)
    out0 = jax.tree_util.tree_map(lambda a: jnp.zeros((n,) + a.shape[1:], a.dtype), out_shape)

    def cond(c):
        idx = c[0]
        return jnp.any(idx < n)

    def body(c):
        idx, ray, s, nxt, out = c
        busy = vrun(s) & (idx < n)
        s = _where(busy, vstep(ray, s), s)
        done = ~vrun(s) & (idx < n)
        # the finished lanes write their results; the others write out of bounds (dropped)
        at = jnp.where(done, idx, n)
        res = vfinish(s)
        out = jax.tree_util.tree_map(lambda o, r: o.at[at].set(r, mode="drop"), out, res)
        # free lanes (just finished, or idle since the queue ran dry) take the next rays
        free = done | (idx >= n)
        new_idx = nxt + jnp.cumsum(free, dtype=jnp.int32) - 1
        new_idx = jnp.where(free, jnp.minimum(new_idx, n), idx)
        nxt = nxt + jnp.sum(free, dtype=jnp.int32)
        new_ray = gather(new_idx)
        ray = _where(free, new_ray, ray)
        s = _where(free, vinit(new_ray), s)
        return jnp.minimum(new_idx, n), ray, s, nxt, out

    c = (idx0, ray0, s0, jnp.asarray(lanes, jnp.int32), out0)
    return jax.lax.while_loop(cond, body, c)[-1]
