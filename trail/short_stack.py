"""A stack of k entries held in a ring, updated with selects only (no scatter).

Each entry is a node reference plus its last-child bit (and, for the distance-culling variant,
the entry distance). The last-child bits of all k slots live in one uint32 word (k <= 32).
Pushing onto a full stack overwrites the oldest entry: the ring's bottom is dropped.

The ring has a static ``capacity`` (<= :data:`SLOTS_MAX`) and is a tuple of slots, one value
each (a scalar for one ray, an array [lanes] under vmap, so that the lanes are the minor
dimension of every array). Its logical size ``k <= capacity`` is a Python int (the public
functions: capacity = k) or a traced int32 (the property harness: one compiled traversal, of
capacity 32, serves every k); slots at or past k are never written. It is one body either way:
a traced k only adds the masks that a static one resolves in Python.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax.numpy as jnp

U32 = jnp.uint32

SLOTS_MAX = 32
"""The longest ring (the largest k of R(k))."""


class Stack(NamedTuple):
    ref: tuple  # capacity int32 node / leaf references, one per ring slot
    last: Optional[jnp.ndarray]  # uint32, bit s = last-child bit of ring slot s (k <= 32); None
    dist: Optional[tuple]  # capacity entry distances, or None when not stored
    top: jnp.ndarray  # int32 ring slot of the top entry
    size: jnp.ndarray  # int32 entries held (<= k)


def empty(capacity: int, k, *, with_last: bool, with_dist: bool, dtype) -> Stack:
    """An empty ring of ``capacity`` slots, logical size ``k``."""
    if not 0 <= capacity <= SLOTS_MAX:
        raise ValueError(f"capacity={capacity} is outside 0...{SLOTS_MAX}")
    ref = tuple(jnp.zeros((), jnp.int32) for _ in range(capacity))
    dist = tuple(jnp.zeros((), dtype) for _ in range(capacity)) if with_dist else None
    return Stack(ref=ref, last=jnp.zeros((), U32) if with_last else None, dist=dist,
                 top=jnp.asarray(jnp.maximum(k, 1) - 1, jnp.int32), size=jnp.asarray(0, jnp.int32))


def _wrap(d, kk):
    """d mod kk for d in [-kk, kk): one conditional add, not a division."""
    return jnp.where(d < 0, d + kk, d)


def push_many(st: Stack, n_push, entry, k, *, most: Optional[int] = None):
    """Push entries e = 0, 1, ..., n_push-1 in that order (entry n_push-1 ends on top).

    ``entry(e)`` maps an int32 entry number (of any shape) to (ref, last, dist) of that shape.
    When n_push > free slots, the oldest entries (the ring's bottom, then the first pushed
    ones) are overwritten. ``most``: a static bound on n_push, if known (no entry lands twice in
    one slot when most <= k, which spares the lap arithmetic)."""
    kk = jnp.maximum(k, 1)
    n_push = jnp.where(k > 0, n_push, 0)
    laps = most is None or not isinstance(k, int) or most > k
    new_ref, new_dist = list(st.ref), list(st.dist) if st.dist is not None else None
    bits = wmask = jnp.zeros((), U32)
    for s in range(len(new_ref)):
        if isinstance(k, int) and s >= k:
            break
        o = _wrap(s - st.top - 1, kk)  # entry number o, o+k, o+2k ... lands in slot s
        written = o < n_push
        if not isinstance(k, int):
            written = written & (s < k)
        e = o + kk * jnp.maximum((n_push - 1 - o) // kk, 0) if laps else o
        ref, last, dist = entry(e)
        new_ref[s] = jnp.where(written, ref, new_ref[s])
        if new_dist is not None:
            new_dist[s] = jnp.where(written, dist, new_dist[s])
        if st.last is not None:
            bit = U32(1 << s)
            bits = bits | jnp.where(written & last, bit, U32(0))
            wmask = wmask | jnp.where(written, bit, U32(0))
    new_ref = tuple(new_ref)
    new_dist = tuple(new_dist) if new_dist is not None else None
    new_last = (st.last & ~wmask) | bits if st.last is not None else None
    top = (st.top + n_push) % kk if laps else _wrap(st.top + n_push - kk, kk)
    return Stack(new_ref, new_last, new_dist, top, jnp.minimum(st.size + n_push, k))


def _at_top(values, top):
    if not values:  # k = 0: nothing is ever held
        return jnp.zeros(jnp.shape(top), jnp.int32)
    out = values[0]
    for s in range(1, len(values)):
        out = jnp.where(top == s, values[s], out)
    return out


def peek(st: Stack):
    """(ref, last, dist) of the top entry (garbage when empty)."""
    ref = _at_top(st.ref, st.top)
    last = ((st.last >> st.top.astype(U32)) & U32(1)) == 1 if st.last is not None else jnp.asarray(False)
    dist = _at_top(st.dist, st.top) if st.dist is not None else None
    return ref, last, dist


def drop_top(st: Stack, k) -> Stack:
    kk = jnp.maximum(k, 1)
    return st._replace(top=_wrap(st.top - 1, kk), size=jnp.maximum(st.size - 1, 0))
