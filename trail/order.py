"""Child ordering: the one rule every traversal uses to sort a node's hit children.

Children are ordered by (entry distance, slot index). The slot tie-break makes the order a pure
function of the node and the ray, so every re-descent after a restart sees the same order.
The slots are lists (one value per slot: a scalar for one ray, an array [lanes] under vmap).
"""

from __future__ import annotations

import jax.numpy as jnp


def ranks(t_entry, hit):
    """rank[i] = position of slot i among the hit slots, nearest first, and the number of hit
    slots m, for lists of values per slot (a list of int32 back). Ranks of slots that are not
    hit are meaningless."""
    n = len(t_entry)
    rank = []
    for i in range(n):
        r = jnp.zeros(jnp.shape(t_entry[i]), jnp.int32)
        for j in range(n):
            if j != i:  # slot j comes before slot i: nearer, or as near and a lower slot
                before = (t_entry[j] <= t_entry[i]) if j < i else (t_entry[j] < t_entry[i])
                r = r + (before & hit[j]).astype(jnp.int32)
        rank.append(r)
    m = sum(h.astype(jnp.int32) for h in hit)
    return rank, jnp.asarray(m, jnp.int32)


def at_rank(rank, hit, r, values):
    """The value of the slot holding rank r (r: any int32 shape); slot 0's where no hit slot
    holds it (callers mask it). Lists per slot."""
    out = values[0]
    for s in range(1, len(values)):
        out = jnp.where(hit[s] & (rank[s] == r), values[s], out)
    return out
