"""Implementations that declare and report less than they could: thin adapters over the
reference (:mod:`properties.reference`) and the C-ABI example (:mod:`properties.c_abi`), one
per row of a covering array over what an implementation may leave out, each also with
the single-sentinel flaw planted (tests/mutants.py). tests/test_conformance.py runs
``trail check`` and ``trail prove`` on every one; each is reachable as ``conformance:NAME``
(repro files record that name).

A row says, per factor, whether the implementation has it: the culling variants "distance"
and "parent" beside "none", the queries "any" and "all" beside "closest", each optional field
of :class:`properties.Answer` (:data:`properties.reported.OPTIONAL`), the optional batched
call ``trace_batch`` (the C example's own, or for the reference a loop over its ``trace``:
what a pure-Python implementation would write) and, for the reference (float64, watertight),
the declaration ``watertight = True``. Row 0 has none of them: culls ("none",), queries
("closest",), only t, prim and leaves reported, no trace_batch, nothing declared of the
intersector.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math

import numpy as np

from properties import c_abi, protocol, reference
from properties.reported import OPTIONAL

import mutants


def covering_array(factors: int) -> list:
    """Binary rows over ``factors`` columns in which every pair of columns takes each of the
    four value pairs in some row (strength 2), with row 0 all False. The columns are distinct
    vectors of length N, 0 in row 0 and 1 in ceil(N / 2) of the other N - 1 rows (two such
    columns overlap, and each has a 1 where the other has a 0); N is the fewest rows that hold
    ``factors`` of them."""
    n = 2
    while math.comb(n - 1, math.ceil(n / 2)) < factors:
        n += 1
    cols = [[r in ones for r in range(n)]
            for ones in itertools.islice(itertools.combinations(range(1, n), math.ceil(n / 2)), factors)]
    return [tuple(c[r] for c in cols) for r in range(n)]


class Narrowed:
    """``inner()`` (made once, on first use) declaring only ``culls`` and ``queries`` and
    reporting only the optional fields ``reports``: a real implementation of the protocol, its
    answers those of the inner one with the other fields left out (None)."""

    def __init__(self, inner, *, culls, queries, reports, batch=False, watertight=False):
        self._make, self._inner = inner, None
        self.culls, self.queries, self.reports = tuple(culls), tuple(queries), tuple(reports)
        self.watertight = bool(watertight)  # the reference's test is; the C example's is not
        self.batch = bool(batch)
        if batch:
            self.trace_batch = self._trace_batch

    @property
    def inner(self):
        if self._inner is None:
            self._inner = self._make()
        return self._inner

    compare = property(lambda self: self.inner.compare)
    t_tolerance = property(lambda self: self.inner.t_tolerance)

    def __repr__(self):
        return (f"Narrowed(culls={self.culls}, queries={self.queries}, reports={self.reports}, "
                f"batch={self.batch}, watertight={self.watertight})")

    def _trace_batch(self, bvhs, rays, *, k, cull, query):
        """The batched call: the inner implementation's own where it has one, else a loop over
        its ``trace`` concatenated (leaves as R lists)."""
        if cull not in self.culls or query not in self.queries:
            raise ValueError(f"cull={cull!r}, query={query!r}: not declared by {self!r}")
        inner = self.inner
        if hasattr(inner, "trace_batch"):
            answer = inner.trace_batch(bvhs, rays, k=k, cull=cull, query=query)
        else:
            parts = [inner.trace(b, r, k=k, cull=cull, query=query) for b, r in zip(bvhs, rays)]
            fields = {f: None if any(getattr(a, f) is None for a in parts)
                      else np.concatenate([np.asarray(getattr(a, f)) for a in parts])
                      for f in ("t", "prim") + OPTIONAL}
            answer = protocol.Answer(leaves=[list(x) for a in parts for x in a.leaves], **fields)
        return dataclasses.replace(answer, **{f: None for f in OPTIONAL if f not in self.reports})

    def trace(self, bvh, rays, *, k, cull, query):
        if cull not in self.culls or query not in self.queries:  # the harness never asks
            raise ValueError(f"cull={cull!r}, query={query!r}: not declared by {self!r}")
        answer = self.inner.trace(bvh, rays, k=k, cull=cull, query=query)
        assert isinstance(answer, protocol.Answer)
        return dataclasses.replace(answer, **{f: None for f in OPTIONAL if f not in self.reports})


def narrowed(inner, factors, row) -> Narrowed:
    has = dict(zip(factors, row))
    return Narrowed(inner, culls=("none",) + tuple(c for c in ("distance", "parent") if has.get(c)),
                    queries=("closest",) + tuple(q for q in ("any", "all") if has.get(q)),
                    reports=tuple(f for f in OPTIONAL if has[f]), batch=has.get("trace_batch", False),
                    watertight=has.get("watertight", False))


REFERENCE_FACTORS = ("distance", "parent", "any", "all") + OPTIONAL + ("trace_batch", "watertight")
C_FACTORS = ("distance", "any", "all") + OPTIONAL + ("trace_batch",)  # no parent variant, not watertight
REFERENCE_ROWS = covering_array(len(REFERENCE_FACTORS))
C_ROWS = covering_array(len(C_FACTORS))

_c = functools.lru_cache(maxsize=None)(c_abi.CTraversal)  # one compile each, shared by the rows
_c_faulty = functools.lru_cache(maxsize=None)(mutants.CTraversalWithoutTheFix)

for _i, _row in enumerate(REFERENCE_ROWS):
    globals()[f"reference_{_i}"] = narrowed(lambda: reference.traversal, REFERENCE_FACTORS, _row)
    globals()[f"faulty_reference_{_i}"] = narrowed(lambda: mutants.reference_without_the_fix,
                                                   REFERENCE_FACTORS, _row)
for _i, _row in enumerate(C_ROWS):
    globals()[f"c_{_i}"] = narrowed(_c, C_FACTORS, _row)
    globals()[f"faulty_c_{_i}"] = narrowed(_c_faulty, C_FACTORS, _row)
