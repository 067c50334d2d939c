"""Child ordering: the one rule every traversal uses to sort a node's hit children.

Children are ordered by (entry distance, slot index). The slot tie-break makes the order a pure
function of the node and the ray, so every re-descent after a restart sees the same order.
"""

from __future__ import annotations

import jax.numpy as jnp


def ranks(t_entry, hit):
    """rank[i] = position of slot i among the hit slots, nearest first ([N] int32), and the
    number of hit slots m. Ranks of slots that are not hit are meaningless."""
    n = t_entry.shape[0]
    idx = jnp.arange(n)
    tj, ti = t_entry[None, :], t_entry[:, None]
    before = (tj < ti) | ((tj == ti) & (idx[None, :] < idx[:, None]))  # [i, j]: j comes before i
    rank = jnp.sum(before & hit[None, :], axis=1).astype(jnp.int32)
    return rank, jnp.sum(hit).astype(jnp.int32)


def slots_at(rank, hit, r):
    """The slot holding rank r (r: [...] int32), as an int32 array of r's shape; a rank that no
    hit slot holds gives 0 (callers mask it)."""
    n = rank.shape[0]
    match = hit & (rank == jnp.asarray(r)[..., None])
    return jnp.sum(jnp.where(match, jnp.arange(n, dtype=jnp.int32), 0), axis=-1)
