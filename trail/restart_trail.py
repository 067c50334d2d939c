"""The restart trail, packed into unsigned 32-bit words.

One counter per level of interior nodes, ``b = ceil(log2 N)`` bits each, ``32 // b`` levels per
word (level L: word L // lpw, bit offset (L % lpw) * b; no counter straddles two words).

Encoding (the single sentinel, b bits; see ALGORITHM.md):
- ``c < N-1``: the c nearest hit children at that level are finished;
- ``c = N-1`` (the sentinel S): the farthest remaining hit child is being traversed, so a pop
  skips the level.

The flaw and its fix. A pop that increments a counter from N-2 to N-1 means "N-1 finished",
not "the last child is in progress"; if the ray has shrunk since, so that the N-th child is
culled, reading that N-1 as the sentinel on the next restart re-enters the farthest remaining
child, which is finished (a leaf visited twice). The information to tell the two meanings apart
is already in the trail: a restart happens right after a pop has incremented level p and cleared
every deeper level, so on the re-descent **the deepest non-zero counter is the one the pop just
incremented**, and only it can carry the "N-1 finished" meaning; every other N-1 is a real
sentinel. :func:`deeper_zero` is that test. This keeps b = ceil(log2 N) bits per level (the
paper's N+1-valued encoding needs ceil(log2(N+1)), one more bit for N = 2, 4, 8, 16) and is
Laine's binary rule for the same case: after a pop, the counter says "go to the next child",
and if the next child is no longer hit the level is done.
"""

from __future__ import annotations

import jax.lax as lax
import jax.numpy as jnp

from .bvh import levels_per_word, trail_bits

U32 = jnp.uint32


def _place(width: int, level):
    lpw = levels_per_word(width)
    b = trail_bits(width)
    return level // lpw, ((level % lpw) * b).astype(U32)


def _mask(width: int):
    return U32((1 << trail_bits(width)) - 1)


def empty(width: int, words: int):
    return jnp.zeros((words,), U32)


def get(trail, width: int, level):
    w, sh = _place(width, level)
    word = jnp.sum(jnp.where(jnp.arange(trail.shape[0]) == w, trail, U32(0)), dtype=U32)
    return ((word >> sh) & _mask(width)).astype(jnp.int32)


def set(trail, width: int, level, value):
    w, sh = _place(width, level)
    cleared = trail & ~(_mask(width) << sh)
    updated = cleared | (value.astype(U32) << sh)
    return jnp.where(jnp.arange(trail.shape[0]) == w, updated, trail)


def _above(width: int, level, inclusive: bool):
    """Per word, the bit mask of the fields of levels > level (>= level if inclusive)."""
    lpw = levels_per_word(width)
    b = trail_bits(width)
    w, sh = _place(width, level)
    first = sh if inclusive else sh + U32(b)
    # bits [first, 32) of word w; all bits of later words; none of earlier ones
    used = U32((1 << (lpw * b)) - 1) if lpw * b < 32 else U32(0xFFFFFFFF)
    in_word = jnp.where(first >= 32, U32(0), (U32(0xFFFFFFFF) << jnp.minimum(first, U32(31))) & used)
    return w, in_word, used


def deeper_zero(trail, width: int, level):
    """True when every counter deeper than ``level`` is zero."""
    w, in_word, used = _above(width, level, inclusive=False)
    i = jnp.arange(trail.shape[0])
    masks = jnp.where(i < w, U32(0), jnp.where(i == w, in_word, used))
    return jnp.all((trail & masks) == 0)


def _field_low_bits(width: int):
    b = trail_bits(width)
    lpw = levels_per_word(width)
    return sum(1 << (f * b) for f in range(lpw))


def pop(trail, width: int, below):
    """The pop's trail update. Finds the deepest level p <= ``below`` whose counter is not the
    sentinel N-1, increments it and clears every deeper counter.

    Returns (trail', p, found); ``found`` False means the traversal is done (trail unchanged).
    ``below`` < 0 (a pop from the root) finds nothing."""
    b = trail_bits(width)
    lpw = levels_per_word(width)
    words = trail.shape[0]
    sentinel_pattern = U32(sum((width - 1) << (f * b) for f in range(lpw)))
    low = U32(_field_low_bits(width))
    x = trail ^ sentinel_pattern  # a field is zero exactly where its counter is the sentinel
    y = x
    for s in range(1, b):
        y = y | (x >> U32(s))
    not_sentinel = y & low  # low bit of each field set where counter != N-1
    # keep levels <= below
    limit = jnp.maximum(below, -1)
    wl, shl = _place(width, jnp.maximum(limit, 0))
    i = jnp.arange(words)
    upto = jnp.where(shl + U32(b) >= 32, U32(0xFFFFFFFF), (U32(1) << (shl + U32(b))) - U32(1))
    keep = jnp.where(i < wl, U32(0xFFFFFFFF), jnp.where(i == wl, upto, U32(0)))
    keep = jnp.where(limit < 0, U32(0), keep)
    cand = not_sentinel & keep
    top_bit = 31 - lax.clz(cand).astype(jnp.int32)
    level_in_word = jnp.where(cand != 0, top_bit // b, -1)
    levels = jnp.where(cand != 0, i * lpw + level_in_word, -1)
    p = jnp.max(levels).astype(jnp.int32)
    found = p >= 0
    pc = jnp.maximum(p, 0)
    inc = get(trail, width, pc) + 1
    t2 = set(trail, width, pc, inc)
    w, in_word, used = _above(width, pc, inclusive=False)
    clear = jnp.where(i < w, U32(0), jnp.where(i == w, in_word, used))
    t2 = t2 & ~clear
    return jnp.where(found, t2, trail), p, found


def unpack(trail, width: int, levels: int):
    """All counters as an int array [levels] (for instrumentation and tests)."""
    return jnp.stack([get(trail, width, jnp.asarray(lv)) for lv in range(max(levels, 1))])[:levels]
