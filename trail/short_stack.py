"""A stack of k entries held in a ring, updated with selects only (no scatter).

Each entry is a node reference plus its last-child bit (and, for the distance-culling variant,
the entry distance). The last-child bits of all k slots live in one uint32 word (k <= 32).
Pushing onto a full stack overwrites the oldest entry: the ring's bottom is dropped. The full
stack of the reference traversal F is this same ring with k large enough never to overflow.

The ring's arrays have a static ``capacity``; the logical size ``k <= capacity`` is either the
same Python int (the production path) or a traced int32 (one compiled traversal serves every k
in the property harness). Slots at or past k are never written.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

U32 = jnp.uint32


class Stack(NamedTuple):
    ref: jnp.ndarray  # [k] int32 node / leaf references
    last: jnp.ndarray  # [] uint32, bit s = last-child bit of ring slot s (k <= 32) or [0]
    dist: jnp.ndarray  # [k] entry distances, or [0] when not stored
    top: jnp.ndarray  # [] int32 ring slot of the top entry
    size: jnp.ndarray  # [] int32 entries held (<= k)


def empty(capacity: int, k, *, with_last: bool, with_dist: bool, dtype) -> Stack:
    return Stack(
        ref=jnp.zeros((capacity,), jnp.int32),
        last=jnp.zeros((), U32) if with_last else jnp.zeros((0,), U32),
        dist=jnp.zeros((capacity if with_dist else 0,), dtype),
        top=jnp.asarray(jnp.maximum(k, 1) - 1, jnp.int32),
        size=jnp.asarray(0, jnp.int32),
    )


def push_many(st: Stack, n_push, entry, k):
    """Push entries e = 0, 1, ..., n_push-1 in that order (entry n_push-1 ends on top).

    ``entry(e)`` maps an int32 array of entry numbers to (ref, last, dist) arrays of the same
    shape. When n_push > free slots, the oldest entries (the ring's bottom, then the first
    pushed ones) are overwritten."""
    kk = jnp.maximum(k, 1)
    n_push = jnp.where(k > 0, n_push, 0)
    s = jnp.arange(st.ref.shape[0], dtype=jnp.int32)
    o = (s - st.top - 1) % kk  # entry number o, o+k, o+2k ... lands in slot s
    written = (o < n_push) & (s < k)
    e = o + kk * jnp.maximum((n_push - 1 - o) // kk, 0)
    ref, last, dist = entry(e)
    new_ref = jnp.where(written, ref, st.ref)
    if st.last.ndim == 0:
        bits = jnp.sum(jnp.where(written & last, U32(1) << s.astype(U32), U32(0)), dtype=U32)
        wmask = jnp.sum(jnp.where(written, U32(1) << s.astype(U32), U32(0)), dtype=U32)
        new_last = (st.last & ~wmask) | bits
    else:
        new_last = st.last
    new_dist = jnp.where(written, dist, st.dist) if st.dist.shape[0] else st.dist
    return Stack(new_ref, new_last, new_dist, (st.top + n_push) % kk, jnp.minimum(st.size + n_push, k))


def peek(st: Stack):
    """(ref, last, dist) of the top entry (garbage when empty)."""
    at = jnp.arange(st.ref.shape[0]) == st.top
    ref = jnp.sum(jnp.where(at, st.ref, 0)).astype(jnp.int32)
    last = ((st.last >> st.top.astype(U32)) & U32(1)) == 1 if st.last.ndim == 0 else jnp.asarray(False)
    dist = jnp.sum(jnp.where(at, st.dist, 0)) if st.dist.shape[0] else None
    return ref, last, dist


def drop_top(st: Stack, k) -> Stack:
    return st._replace(top=(st.top - 1) % jnp.maximum(k, 1), size=jnp.maximum(st.size - 1, 0))
