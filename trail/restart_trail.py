"""The restart trail, packed into unsigned 32-bit words.

One counter per level of interior nodes, ``b = ceil(log2 N)`` bits each, ``32 // b`` levels per
word (level L: word L // lpw, bit offset (L % lpw) * b; no counter straddles two words). The
trail is a tuple of words (one value per word: a scalar for one ray, an array [lanes] under
vmap).

Encoding (the single sentinel, b bits):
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

import functools

import jax.lax as lax
import jax.numpy as jnp

from .bvh import MAX_TRAIL_WORDS, trail_bits

U32 = jnp.uint32
I32 = jnp.int32
MAX_BITS = trail_bits(16)
ALL = 0xFFFFFFFF


class Layout:
    """Bits per counter, levels per word and the sentinel for a width that is either a Python
    int (everything below folds to constants: the production path) or a traced int32 (one
    compiled traversal serves every width: the property harness)."""

    def __init__(self, width):
        if isinstance(width, int):
            b = trail_bits(width)
            lpw = 32 // b
            self.bits, self.lpw, self.sentinel = b, lpw, width - 1
            self.mask = U32((1 << b) - 1)
            self.low = U32(sum(1 << (f * b) for f in range(lpw)))
            self.pattern = U32(sum((width - 1) << (f * b) for f in range(lpw)))
            self.used = U32(ALL if lpw * b >= 32 else (1 << (lpw * b)) - 1)
            self.width = width
            return
        w = jnp.asarray(width, I32)
        self.bits = jnp.maximum(1, 32 - lax.clz((w - 1).astype(U32)).astype(I32))
        self.width = w
        self.lpw = 32 // self.bits
        self.sentinel = self.width - 1
        self.mask = (U32(1) << self.bits.astype(U32)) - U32(1)
        fields = jnp.arange(32, dtype=I32)
        live = fields < self.lpw
        shifts = (fields * self.bits).astype(U32)
        self.low = jnp.sum(jnp.where(live, U32(1) << jnp.minimum(shifts, U32(31)), U32(0)), dtype=U32)
        self.pattern = jnp.sum(jnp.where(live, self.sentinel.astype(U32) << jnp.minimum(shifts, U32(31)),
                                         U32(0)), dtype=U32)
        used_bits = (self.lpw * self.bits).astype(U32)
        self.used = jnp.where(used_bits >= 32, U32(ALL), (U32(1) << used_bits) - U32(1))

    def place(self, level, words: int):
        """(word, bit offset) of ``level``'s counter in a trail of ``words`` words (comparisons,
        not a division: ``words`` is small)."""
        level = jnp.asarray(level, I32)
        w = sum((level >= i * self.lpw).astype(I32) for i in range(1, words)) if words > 1 \
            else jnp.zeros_like(level)
        return w, ((level - w * self.lpw) * self.bits).astype(U32)


def empty(words: int):
    return tuple(jnp.zeros((), U32) for _ in range(words))


def _select(trail, w):
    out = trail[0]
    for i in range(1, len(trail)):
        out = jnp.where(w == i, trail[i], out)
    return out


def get(trail, lay: Layout, level):
    w, sh = lay.place(level, len(trail))
    return ((_select(trail, w) >> sh) & lay.mask).astype(I32)


def set(trail, lay: Layout, level, value):
    w, sh = lay.place(level, len(trail))
    v = jnp.asarray(value).astype(U32) << sh
    clear = ~(lay.mask << sh)
    return tuple(jnp.where(w == i, (t & clear) | v, t) for i, t in enumerate(trail))


def _deeper_masks(trail, lay: Layout, level):
    """Per word, the bits of the counters of levels deeper than ``level``."""
    w, sh = lay.place(level, len(trail))
    first = sh + jnp.asarray(lay.bits).astype(U32)
    in_word = jnp.where(first >= 32, U32(0), (U32(ALL) << jnp.minimum(first, U32(31))) & lay.used)
    return tuple(jnp.where(w > i, U32(0), jnp.where(w == i, in_word, lay.used)) for i in range(len(trail)))


def deeper_zero(trail, lay: Layout, level):
    """True when every counter deeper than ``level`` is zero."""
    masks = _deeper_masks(trail, lay, level)
    return functools.reduce(jnp.logical_and, [(t & m) == 0 for t, m in zip(trail, masks)])


def pop(trail, lay: Layout, below):
    """The pop's trail update. Finds the deepest level p <= ``below`` whose counter is not the
    sentinel N-1, increments it and clears every deeper counter.

    Returns (trail', p, found); ``found`` False means the traversal is done (trail unchanged).
    ``below`` < 0 (a pop from the root) finds nothing."""
    below = jnp.asarray(below, I32)
    wl, shl = lay.place(jnp.maximum(below, 0), len(trail))
    top = shl + jnp.asarray(lay.bits).astype(U32)
    upto = jnp.where(top >= 32, U32(ALL), (U32(1) << jnp.minimum(top, U32(31))) - U32(1))
    p = jnp.full(jnp.shape(below), -1, I32)
    for i, word in enumerate(trail):
        x = word ^ lay.pattern  # a field is zero exactly where its counter is the sentinel
        y = x
        for s in range(1, MAX_BITS):
            if isinstance(lay.bits, int):
                if s < lay.bits:
                    y = y | (x >> U32(s))
            else:
                y = y | jnp.where(s < lay.bits, x >> U32(s), U32(0))
        not_sentinel = y & lay.low  # low bit of each field set where counter != N-1
        keep = jnp.where(wl > i, U32(ALL), jnp.where(wl == i, upto, U32(0)))
        cand = not_sentinel & jnp.where(below < 0, U32(0), keep)
        top_bit = 31 - lax.clz(cand).astype(I32)
        p = jnp.where(cand != 0, i * lay.lpw + top_bit // lay.bits, p)  # deeper words win
    found = p >= 0
    pc = jnp.maximum(p, 0)
    bumped = set(trail, lay, pc, get(trail, lay, pc) + 1)
    bumped = tuple(b & ~m for b, m in zip(bumped, _deeper_masks(trail, lay, pc)))
    return tuple(jnp.where(found, b, t) for b, t in zip(bumped, trail)), p, found


def unpack(trail, lay: Layout, levels: int):
    """All counters as an int array [levels] (for instrumentation and tests)."""
    return jnp.stack([get(trail, lay, lv) for lv in range(max(levels, 1))])[:levels]


__all__ = ["Layout", "MAX_TRAIL_WORDS", "deeper_zero", "empty", "get", "pop", "set", "unpack"]
