"""The optional fields of an answer, and what each theorem judges where one is missing.

An implementation of :class:`properties.Traversal` must report ``t``, ``prim`` and the leaves
it visited; the other fields of :class:`properties.Answer` (:data:`OPTIONAL`) it may leave
out. The rule, stated once here for ``trail check``, ``trail fuzz`` and ``trail replay``
(:mod:`properties.theorems`, one case at a time) and for ``trail prove``
(:mod:`properties.exhaustive`, every configuration at once): **a clause of a theorem that
reads an optional field is judged only where every traversal it compares reports that field**.
Where one does not, the clause judges what :data:`WHEN_MISSING` says (a weaker claim, or
nothing), never a stand-in value: a field left out is not a zero.

The clauses below are the only code that judges an optional field. Each takes :class:`Runs`
(numpy arrays with any common leading shape: the rays of one case, or configurations x
variants in the prover; they broadcast against each other) and returns a boolean mask,
True where the clause is violated.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

OPTIONAL = ("u", "v", "n_hits", "steps", "restarts", "max_stack", "exhausted")
BIT = {f: np.uint8(1 << i) for i, f in enumerate(OPTIONAL)}
EVERY = np.uint8(sum(int(b) for b in BIT.values()))  # every optional field reported


class Runs(NamedTuple):
    """Plain numpy results of traversals; every array has the same leading dimensions,
    ``leaves`` one more (the visit record: leaf ids, -1 past ``n_leaves``; ``n_leaves`` larger
    than the record means it overflowed). ``reported``: uint8, a bit per field of
    :data:`OPTIONAL` (:data:`BIT`) that the traversal reported; an unreported field holds 0
    and is never read by a clause."""

    t: np.ndarray
    prim: np.ndarray  # -1: no hit
    u: np.ndarray
    v: np.ndarray
    n_hits: np.ndarray
    leaves: np.ndarray
    n_leaves: np.ndarray
    steps: np.ndarray
    restarts: np.ndarray
    max_stack: np.ndarray
    exhausted: np.ndarray
    reported: np.ndarray


def optional_of(result) -> dict:
    """The :data:`OPTIONAL` fields of a :class:`properties.harness.Result` (what
    :func:`properties.protocol.run` returns), None where the implementation did not report one."""
    s = result.stats
    return {"u": result.u, "v": result.v, "n_hits": result.n_hits, "steps": s.steps,
            "restarts": s.restarts, "max_stack": s.max_stack, "exhausted": s.exhausted}


def runs_of(result) -> Runs:
    """A :class:`properties.harness.Result` as :class:`Runs`."""
    n = np.shape(result.t)
    given = optional_of(result)
    reported = np.uint8(sum(int(BIT[f]) for f, x in given.items() if x is not None))
    zero = {"u": 0.0, "v": 0.0, "exhausted": False}
    vals = {f: np.zeros(n, type(zero.get(f, 0))) if x is None else np.asarray(x) for f, x in given.items()}
    return Runs(t=np.asarray(result.t), prim=np.asarray(result.prim), leaves=np.asarray(result.leaves),
                n_leaves=np.asarray(result.n_leaves), reported=np.full(n, reported, np.uint8), **vals)


def has(r: Runs, *fields) -> np.ndarray:
    """Where ``r`` reports every one of ``fields``."""
    bits = np.uint8(sum(int(BIT[f]) for f in fields))
    return (r.reported & bits) == bits


def bits_of(x) -> np.ndarray:
    """A float array's bits (float64 as uint64, anything else as float32's uint32)."""
    x = np.asarray(x)
    return x.view(np.uint64) if x.dtype == np.float64 else x.astype(np.float32).view(np.uint32)


def _equal(x, y, bits: bool):
    if bits:
        return bits_of(x) == bits_of(y)
    return (x == y) | ((x != x) & (y != y))  # NaN equals NaN


# ------------------------------------------------------------------------------ the clauses

def hit_fields_differ(a: Runs, b: Runs, *, bits: bool) -> dict:
    """Per field of the hit (t, prim, u, v), where a and b differ: t and prim always, u and v
    where both report them. ``bits``: t, u, v compared as bits (else as values, NaN equal to
    NaN)."""
    out = {"t": ~_equal(a.t, b.t, bits), "prim": np.asarray(a.prim) != np.asarray(b.prim)}
    for f in ("u", "v"):
        out[f] = ~_equal(getattr(a, f), getattr(b, f), bits) & has(a, f) & has(b, f)
    return out


def hit_differs(a: Runs, b: Runs, *, bits: bool) -> np.ndarray:
    """Where a and b return different hits (:func:`hit_fields_differ`)."""
    d = hit_fields_differ(a, b, bits=bits)
    return d["t"] | d["prim"] | d["u"] | d["v"]


def gave_up(r: Runs) -> np.ndarray:
    """Where r says it gave up at an iteration cap of its own (judged where it reports
    ``exhausted``; without it, a traversal that returns has ended)."""
    return r.exhausted.astype(bool) & has(r, "exhausted")


def count_differs(a: Runs, b: Runs) -> np.ndarray:
    """Where a and b count different hits (where both report ``n_hits``)."""
    return (a.n_hits != b.n_hits) & has(a, "n_hits") & has(b, "n_hits")


def occlusion_differs(any_hit: Runs, all_hits: Runs) -> np.ndarray:
    """Where an any-hit query finds a hit and an all-hits query counts none, or the reverse
    (where the all-hits query reports ``n_hits``)."""
    return ((any_hit.prim >= 0) != (all_hits.n_hits > 0)) & has(all_hits, "n_hits")


def stack_use(f: Runs, full_stack_size) -> np.ndarray:
    """F's deepest stack use: its ``max_stack`` where reported, else the most a full stack can
    hold, ``full_stack_size`` (depth * (N - 1)): the precondition "k >= F's stack use" is then
    met only by a k that no traversal of the tree can overflow."""
    return np.where(has(f, "max_stack"), f.max_stack, full_stack_size)


def restarted(r: Runs) -> np.ndarray:
    """Where r restarted (where it reports ``restarts``)."""
    return (r.restarts != 0) & has(r, "restarts")


def steps_differ(a: Runs, b: Runs) -> np.ndarray:
    """Where a and b took different steps (where both report ``steps``)."""
    return (a.steps != b.steps) & has(a, "steps") & has(b, "steps")


def record_valid(leaves, n) -> np.ndarray:
    """Which entries of visit records ``leaves`` [..., V] with counts ``n`` hold a leaf."""
    cap = leaves.shape[-1]
    return np.arange(cap, dtype=np.int32) < np.minimum(n, cap)[..., None]


def record_differs(a: Runs, b: Runs) -> np.ndarray:
    """Where a and b visited different leaves or in a different order: the counts differ, or
    an entry both records hold differs (``leaves`` is required: no optional field)."""
    la, lb = np.asarray(a.leaves), np.asarray(b.leaves)
    va, vb = record_valid(la, np.asarray(a.n_leaves)), record_valid(lb, np.asarray(b.n_leaves))
    cap = max(la.shape[-1], lb.shape[-1])
    if la.shape[-1] != lb.shape[-1]:
        def pad(x, fill):
            return np.concatenate([x, np.full(x.shape[:-1] + (cap - x.shape[-1],), fill, x.dtype)], -1)
        la, lb, va, vb = pad(la, -1), pad(lb, -1), pad(va, False), pad(vb, False)
    return (np.asarray(a.n_leaves) != np.asarray(b.n_leaves)) | ((la != lb) & va & vb).any(axis=-1)


def over_k(r: Runs, k) -> np.ndarray:
    """Where r held more than k short-stack entries (where it reports ``max_stack``)."""
    return (r.max_stack > k) & has(r, "max_stack")


def over_full(r: Runs, f: Runs) -> np.ndarray:
    """Where R(k) held more entries than F (where both report ``max_stack``)."""
    return (r.max_stack > f.max_stack) & has(r, "max_stack") & has(f, "max_stack")


def restarts_over_steps(r: Runs, f: Runs) -> np.ndarray:
    """Where R(k) restarted more often than F took steps (where R reports ``restarts`` and F
    ``steps``): each restart follows the pop of a finished reference."""
    return (r.restarts > f.steps) & has(r, "restarts") & has(f, "steps")


def step_bound(r: Runs, f: Runs, depth, parent) -> np.ndarray:
    """The bound on R(k)'s steps: steps(F) + restarts * depth (+ steps(F) more where
    ``parent``: the parent variant re-intersects the nodes it pushed)."""
    return f.steps + r.restarts * depth + np.where(parent, f.steps, 0)


def steps_over_bound(r: Runs, f: Runs, depth, parent) -> np.ndarray:
    """Where R(k) took more steps than :func:`step_bound` (where R reports ``steps`` and
    ``restarts`` and F ``steps``)."""
    return (r.steps > step_bound(r, f, depth, parent)) & has(r, "steps", "restarts") & has(f, "steps")


def leaves_over_bound(r: Runs, leaves) -> np.ndarray:
    """Where R(k) visited more leaves than every one of the tree's ``leaves`` once per descent:
    leaves * (restarts + 1) where it reports ``restarts``, else leaves (every leaf once: no
    leaf twice, theorem 2)."""
    return r.n_leaves > leaves * (np.where(has(r, "restarts"), r.restarts, 0) + 1)


# ------------------------------------------------------------------------------ what is judged

WHEN_MISSING = {
    "closest_hit_bit_identical": (
        ("u, v", "t and prim are compared bit for bit; u and v only where both traversals "
                 "compared report them"),
        ("exhausted", "R(k) giving up is not judged (the call returned)"),
    ),
    "no_leaf_twice_and_visit_sets": (
        ("any", "nothing changes: it reads only the required leaves"),
    ),
    "fixed_interval_same_visits": (
        ("u, v", "the any-hit and all-hits answers are compared on t and prim"),
        ("n_hits", "hit counts (R(k) against F) and occlusion (the any-hit answer against the "
                   "all-hits count) are not compared; the leaves still are, entry for entry"),
    ),
    "enough_stack_means_no_restart": (
        ("max_stack", "the precondition k >= F's stack use takes the full stack's size, "
                      "depth * (N - 1), for F's: judged only where k reaches it"),
        ("restarts", "R(k) is not judged on restarting; its leaves must still be F's"),
        ("steps", "steps are not compared; the leaves are"),
    ),
    "terminates_within_bound": (
        ("exhausted", "the call returning is what is judged"),
        ("max_stack", "at most k entries held, and no more than F's, are not judged"),
        ("restarts", "restarts <= steps(F) and the step bound are not judged; leaf visits "
                     "are bounded by every leaf once (no leaf twice), not once per descent"),
        ("steps", "restarts <= steps(F) and steps(R) <= steps(F) + restarts * depth are not "
                  "judged (R's or F's steps missing)"),
    ),
    "agrees_with_embree": (
        ("any", "nothing changes: it reads only t and prim"),
    ),
    "hard_cases_bit_identical": (
        ("u, v", "t and prim are compared bit for bit; u and v only where both report them"),
    ),
    "hard_cases_all_hits_parity": (
        ("n_hits", "nothing is judged (the count is the claim); stated only for exactly_once"),
    ),
    "rays_from_inside_hit": (
        ("any", "nothing changes: it reads only t and prim; stated only for watertight"),
    ),
    "all_hits_parity": (
        ("n_hits", "nothing is judged (the count is the claim); stated only for exactly_once"),
    ),
    "conformance_square_hits_once": (
        ("n_hits", "every ray must still hit (watertight); the count of exactly 1 is judged only "
                   "where exactly_once is declared and n_hits reported"),
    ),
}
"""Per theorem stated for any implementation (every one of :mod:`properties.theorems` that
takes ``impl``; ``trail prove`` checks the first five, :data:`properties.exhaustive.REPLAYS`):
(fields missing, what the theorem judges without them). ``docs/byo-traversal.md`` prints this
table (``tests/test_conformance.py`` checks the copy)."""


def when_missing_table() -> str:
    """:data:`WHEN_MISSING` as the Markdown table of ``docs/byo-traversal.md``."""
    rows = ["| theorem | field missing | what it judges without it |", "|---|---|---|"]
    for theorem, entries in WHEN_MISSING.items():
        for i, (fields, what) in enumerate(entries):
            rows.append(f"| {'`' + theorem + '`' if i == 0 else ''} | {fields} | {what} |")
    return "\n".join(rows)
