"""trail.validate names the violation of every invariant of the scene model: one mutant of a
valid built BVH per check (the validator is vectorised; each check must still fire), through the
compiled verdict (trail.validity) and through the numpy checks alone; and the two verdicts agree
on random corruptions of small trees."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trail.build import build_from_triangles
from trail.bvh import BVH, EMPTY, LEAF, NODE, InvalidBVH, validate


def base():
    tri = np.random.default_rng(0).normal(size=(60, 3, 3))
    bvh = build_from_triangles(tri, 4, max_leaf=2, method="ploc")
    return {k: np.array(x) for k, x in bvh.to_numpy().items()}, bvh


def first(a, kind, node=None):
    at = np.argwhere(a["kind"] == kind)
    if node is not None:
        at = at[at[:, 0] == node]
    return tuple(at[0])


def m_kind(a):
    a["kind"][0, 0] = 3


def m_nan_tri(a):
    a["tri"][5, 1, 2] = np.nan


def m_empty_box(a):
    n, s = first(a, EMPTY)
    a["lo"][n, s] = 0.0


def m_inverted_box(a):
    n, s = first(a, LEAF)
    a["lo"][n, s, 0] = a["hi"][n, s, 0] + 1


def m_child_before_parent(a):
    n, s = first(a, NODE)
    a["index"][n, s] = n


def m_interior_count(a):
    n, s = first(a, NODE)
    a["count"][n, s] = 1


def m_empty_index(a):
    n, s = first(a, EMPTY)
    a["index"][n, s] = 1


def m_twice(a):
    n, s = first(a, NODE, node=0)
    t = first(a, LEAF, node=0)[1] if (a["kind"][0] == LEAF).any() else (s + 1) % a["kind"].shape[1]
    a["kind"][0, t], a["index"][0, t], a["count"][0, t] = NODE, a["index"][n, s], 0
    a["lo"][0, t], a["hi"][0, t] = a["lo"][n, s], a["hi"][n, s]


def m_no_children(a):
    n, s = first(a, NODE)
    c = a["index"][n, s]
    a["kind"][c], a["index"][c], a["count"][c] = EMPTY, 0, 0
    a["lo"][c], a["hi"][c] = np.inf, -np.inf


def m_parent_box(a):
    n, s = first(a, NODE)
    a["hi"][n, s] = a["lo"][n, s]


def m_leaf_count(a):
    n, s = first(a, LEAF)
    a["count"][n, s] = 0


def m_leaf_rows(a):
    n, s = first(a, LEAF)
    a["index"][n, s] = a["tri"].shape[0]


def m_shared_row(a):
    leaves = np.argwhere(a["kind"] == LEAF)
    (n1, s1), (n2, s2) = leaves[0], leaves[1]
    a["index"][n2, s2] = a["index"][n1, s1]


def m_overlap(a):
    # a leaf takes the next leaf's first row as well, every row still in a leaf; every used box is
    # made one box around everything, so no other check fails (static max_leaf raised to 16)
    used = a["kind"] != EMPTY
    a["lo"][used], a["hi"][used] = -1e3, 1e3
    firsts = set(a["index"][a["kind"] == LEAF].tolist())
    for n, s in np.argwhere(a["kind"] == LEAF):
        if a["index"][n, s] + a["count"][n, s] in firsts:
            a["count"][n, s] += 1
            return
    raise AssertionError("no leaf ends where another begins")


def m_leaf_box(a):
    n, s = first(a, LEAF)
    a["tri"][a["index"][n, s], 0] = a["hi"][n, s] + 1


def m_unreachable(a):
    for f in ("lo", "hi", "kind", "index", "count"):
        a[f] = np.concatenate([a[f], a[f][-1:]])


def m_prim_negative(a):
    a["prim"][3] = -1


def m_prim_duplicate(a):
    a["prim"][3] = a["prim"][4]


def m_padding_prim(a):
    a["tri"] = np.concatenate([a["tri"], a["tri"][:1]])
    a["prim"] = np.concatenate([a["prim"], [99]]).astype(np.int32)


MUTANTS = [
    (m_kind, {}, r"kind=3 is not EMPTY/NODE/LEAF"),
    (m_nan_tri, {}, r"triangle row 5 has a non-finite vertex"),
    (m_empty_box, {}, r"an EMPTY slot must hold lo=\+inf, hi=-inf"),
    (m_inverted_box, {}, r"is not finite with lo <= hi"),
    (m_child_before_parent, {}, r"children follow their parent"),
    (m_interior_count, {}, r"interior child has count=1, expected 0"),
    (m_empty_index, {}, r"EMPTY slot has index=1 count=0, expected 0 and 0"),
    (m_twice, {}, r"is referenced twice"),
    (m_no_children, {}, r"has no children"),
    (m_parent_box, {}, r"does not bound its children's boxes"),
    (m_leaf_count, {}, r"leaf count=0 is outside 1\.\.\.16"),
    (m_leaf_rows, {}, r"are outside the 60 triangle rows"),
    (m_shared_row, {}, r"is in two leaves"),
    (m_overlap, dict(max_leaf=16), r"is in two leaves"),
    (m_leaf_box, {}, r"does not bound its triangles"),
    (m_unreachable, {}, r"is not reachable from the root"),
    (m_prim_negative, {}, r"triangle row 3 is in a leaf but has prim=-1"),
    (m_prim_duplicate, {}, r"appears in more than one triangle row"),
    (m_padding_prim, {}, r"triangle row 60 \(prim 99\) is in no leaf"),
    (None, dict(depth=-1), r"static depth=.* but the tree has"),
    (None, dict(max_leaf=1), r"static max_leaf=1 but a leaf holds 2 triangles"),
    (None, dict(depth=129), r"tree depth 129 exceeds the restart trail's limit"),
]


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("mutate, static, message", MUTANTS,
                         ids=[m[0].__name__ if m[0] else next(iter(m[1])) for m in MUTANTS])
def test_validate_names_each_violation(mutate, static, message, compiled):
    # compiled: trail.validity.holds must find the violation (else validate returns quietly)
    a, bvh = base()
    original = BVH(**a, width=bvh.width, depth=bvh.depth, max_leaf=bvh.max_leaf)
    validate(original, compiled=compiled)
    if mutate is not None:
        mutate(a)
    fields = dict(width=bvh.width, depth=bvh.depth, max_leaf=bvh.max_leaf)
    if static.get("depth") == -1:
        static = dict(depth=bvh.depth - 1)
    fields.update(static)
    with pytest.raises(InvalidBVH, match=message):
        validate(BVH(**a, **fields), compiled=compiled)


def _verdict(fields, static, compiled):
    try:
        validate(BVH(**fields, **static), compiled=compiled)
    except InvalidBVH:
        return False
    return True


TREES = {}


def _tree(seed, width, method):
    key = seed, width, method
    if key not in TREES:
        tri = np.random.default_rng(seed).normal(size=(24, 3, 3))
        bvh = build_from_triangles(tri, width, max_leaf=3, method=method)
        TREES[key] = ({k: np.array(x) for k, x in bvh.to_numpy().items()},
                      dict(width=bvh.width, depth=bvh.depth, max_leaf=bvh.max_leaf))
    a, static = TREES[key]
    return {k: x.copy() for k, x in a.items()}, dict(static)


VALUES = (0, 1, -1, 2, 3, 7, 16, 17, 24, 2**31 - 1, -2**31, 0.5, -0.5, 1e30, np.inf, -np.inf, np.nan)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 3), width=st.sampled_from([2, 3, 4, 8]),
       method=st.sampled_from(["sah", "ploc", "morton"]),
       edits=st.lists(st.tuples(st.sampled_from(["lo", "hi", "kind", "index", "count", "tri", "prim"]),
                                st.integers(0, 10**6), st.sampled_from(VALUES),
                                st.sampled_from(["set", "add", "copy"])), min_size=1, max_size=3),
       static=st.sampled_from([{}, {"depth": -1}, {"max_leaf": 1}, {"max_leaf": 2}]))
def test_compiled_and_numpy_verdicts_agree_on_corrupted_trees(seed, width, method, edits, static):
    """Property: on a small built tree with up to three entries changed (set to a value, shifted
    by one, or copied from another entry of the same field; the kind, index and count values
    include out-of-range ones, the boxes and vertices infinities and NaN), validate's compiled
    verdict equals its numpy checks' verdict. Preconditions: none (any corruption)."""
    a, fields = _tree(seed, width, method)
    for field, at, value, how in edits:
        x = a[field].reshape(-1)
        i, j = at % x.size, (at // x.size) % x.size
        if how == "copy":
            x[i] = x[j]
        elif field == "kind":
            x[i] = int(value) % 4 if np.isfinite(value) else 3
        elif x.dtype.kind == "i":
            new = (int(x[i]) + 1) if how == "add" else (int(value) if np.isfinite(value) else -1)
            x[i] = np.clip(new, np.iinfo(x.dtype).min, np.iinfo(x.dtype).max)
        else:
            x[i] = x[i] + np.float32(np.ldexp(1, -10)) if how == "add" else value
    if static.get("depth") == -1:
        static = dict(depth=max(1, fields["depth"] - 1))
    fields.update(static)
    assert _verdict(a, fields, True) == _verdict(a, fields, False)
