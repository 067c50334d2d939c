"""Conformance of the bring-your-own path: an implementation that declares any subset of the
culling variants (holding "none") and of the queries (holding "closest"), and reports any
subset of the optional fields, passes `trail check` and `trail prove`; the same implementation
with the single-sentinel flaw planted fails both, and the prover's counterexample is
the smallest one, [leaf1 [- miss]] with R(0). The matrix also covers the optional batched
call (trace_batch present or not) and the intersector's declaration (watertight or not: the
square's theorem stated or reported as not stated). A matrix, not an example: one adapter per row of
a covering array (every pair of choices in some row), over the reference and over the C-ABI
example (tests/conformance.py); the rule that decides what is judged without a field is
properties/reported.py's, shared by the sampled theorems and the prover."""

from __future__ import annotations

import dataclasses
import itertools
import pathlib
import re

import pytest

import conformance as C
from properties import c_abi, reported, runner
from properties import exhaustive as E
from properties import theorems as T
from trail.cli import main

# Prefixes of the tiny bounds' enumeration, smallest first (test_the_limits_hold_their_shapes):
# the first 280 configurations end with [leaf1 [- miss]] (272 ... 279), the smallest
# counterexample of the flaw; each implementation is proved clean on them and on the first 250
# of width 2 (--max-width 2), which end with [leaf1 leaf1], the tree of two leaves hit at one
# distance where a prover that overwrote visit records or read an unreported max_stack or
# restart count as 0 found false counterexamples (it is configuration 1392 of all widths).
SMALLEST, LIMIT = "[leaf1 [- miss]]", 280
CLEAN, CLEAN_LIMIT = "[leaf1 leaf1]", 250


def _run(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out + out.err


def test_the_rows_cover_every_pair():
    for rows, factors in ((C.REFERENCE_ROWS, C.REFERENCE_FACTORS), (C.C_ROWS, C.C_FACTORS)):
        assert all(len(r) == len(factors) for r in rows) and not any(rows[0])
        for a, b in itertools.combinations(range(len(factors)), 2):
            assert {(r[a], r[b]) for r in rows} == {(False, False), (False, True), (True, False), (True, True)}, \
                (factors[a], factors[b])
    assert len(C.REFERENCE_ROWS) == 7 and len(C.C_ROWS) == 7


def _through(bounds) -> dict:
    """Per shape, the configurations up to and including it, in enumeration order."""
    total, out = 0, {}
    for shape in E.shapes(bounds):
        total += len(E.geometries(E.layout(shape).skeleton, bounds.values, bounds.prim_orders).order)
        out[E.describe_shape(shape)] = total
    return out


def test_the_limits_hold_their_shapes():
    tiny = E.BOUNDS["tiny"]
    assert _through(tiny)[SMALLEST] == LIMIT
    assert _through(dataclasses.replace(tiny, max_width=2))[CLEAN] == CLEAN_LIMIT


def _check(spec, tmp_path, capsys, *extra):
    return _run(["check", "--impl", spec, "--repro-dir", str(tmp_path), *extra], capsys)


def _prove(spec, limit, tmp_path, capsys, *extra):
    return _run(["prove", "--impl", spec, "--bounds", "tiny", "--limit", str(limit),
                 "--repro-dir", str(tmp_path), *extra], capsys)


def _judged(out, n) -> dict:
    """The closing table's last row: per theorem, the configurations it judged (of ``n``)."""
    row = re.search(rf"^all +{n} +(\d+) +(\d+) +(\d+) +(\d+) +(\d+) ", out, re.M)
    assert row, out
    return dict(zip(E.THEOREMS, map(int, row.groups())))


def _conforms(name, tmp_path, capsys):
    impl = getattr(C, name)
    properties = [a for t in T.THEOREMS for a in ("--property", t)]
    rc, out = _check(f"conformance:{name}", tmp_path, capsys, "--examples", "2", *properties)
    corpus = sum(len(runner.corpus_cases(t)) for t in T.THEOREMS)
    assert rc == 0 and f"{2 * len(T.THEOREMS) + corpus} examples, 0 failures" in out, out
    fixed = bool({"any", "all"} & set(impl.queries))
    for n, extra in ((LIMIT, ()), (CLEAN_LIMIT, ("--max-width", "2"))):
        rc, out = _prove(f"conformance:{name}", n, tmp_path, capsys, *extra)
        assert rc == 0 and "PROVED for every configuration checked" in out, out
        judged = _judged(out, n)
        assert judged == {**{t: n for t in E.THEOREMS}, "fixed_interval": n * fixed,
                          "no_restart": judged["no_restart"]}, out
        assert 0 < judged["no_restart"] <= n, out  # where k >= F's stack use: some, not all

    # the intersector's declaration: the square (every ray crosses it once) is stated for an
    # implementation declaring watertight, and reported as not stated for the others
    rc, out = _check(f"conformance:{name}", tmp_path, capsys, "--examples", "2",
                     "--property", "conformance_square_hits_once", "--property", "all_hits_parity")
    assert rc == 0 and "all_hits_parity" in out and "does not declare exactly_once=True" in out, out
    if impl.watertight:
        assert re.search(r"conformance_square_hits_once +\d+ ex", out) and "2 examples, 0 failures" in out, out
    else:
        assert "does not declare watertight=True: not run" in out, out

    faulty = f"conformance:faulty_{name}"
    rc, out = _prove(faulty, LIMIT, tmp_path, capsys)
    assert rc == 1 and "COUNTEREXAMPLE (visit_sets)" in out, out
    first = out.split("COUNTEREXAMPLE (visit_sets):\n")[1]
    assert first.startswith("theorem visit_sets fails for R(0) cull=none query=closest\n"
                            f"tree (width 2, depth 2): {SMALLEST}\n"), out
    if "distance" not in impl.culls:
        assert "F+cull closest: not declared" in first, out
    if not impl.reports:
        assert "steps=? restarts=? max_stack=?" in first, out
    # trail check runs the corpus's case of the flaw (fuzz/corpus) first: a leaf tested twice
    rc, out = _check(faulty, tmp_path, capsys, "--property", "no_leaf_twice_and_visit_sets",
                     "--examples", "2")
    assert rc == 1 and "R(0, cull=none) visits a leaf twice: (0, 0)" in out, out


@pytest.mark.parametrize("row", range(len(C.REFERENCE_ROWS)))
def test_the_reference_declaring_and_reporting_less(row, tmp_path, capsys):
    _conforms(f"reference_{row}", tmp_path, capsys)


@pytest.mark.skipif(c_abi.compiler() is None, reason="no C compiler ($CC, cc or gcc) on this machine")
@pytest.mark.parametrize("row", range(len(C.C_ROWS)))
def test_the_c_example_declaring_and_reporting_less(row, tmp_path, capsys):
    _conforms(f"c_{row}", tmp_path, capsys)


def test_an_adapter_leaves_out_what_it_does_not_report():
    from properties import protocol
    from properties.reference import traversal as REF
    from trail.topology import from_topology

    import numpy as np

    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 0, 2], [1, 0, 2], [0, 1, 2]]], np.float32)
    bvh = protocol.Arrays.from_bvh(from_topology([(1,), (0,)], tris, width=2))
    rays = protocol.Rays(np.float32([[0.2, 0.2, 0]]), np.float32([[0, 0, 1]]), np.zeros(1, np.float32),
                         np.full(1, np.inf, np.float32))
    minimal = protocol.run(C.reference_0, bvh, rays, k=0)
    full = protocol.run(REF, bvh, rays, k=0)
    assert minimal.u is None and minimal.n_hits is None and all(x is None for x in (
        minimal.stats.steps, minimal.stats.restarts, minimal.stats.max_stack, minimal.stats.exhausted))
    assert minimal.t.tolist() == full.t.tolist() and minimal.leaves.tolist() == full.leaves.tolist()
    r = reported.runs_of(minimal)
    assert not any(reported.has(r, f).any() for f in reported.OPTIONAL)
    assert reported.has(reported.runs_of(full), *reported.OPTIONAL).all()
    with pytest.raises(ValueError, match="query='any' is not among"):
        protocol.run(C.reference_0, bvh, rays, k=0, query="any")


def test_every_theorem_says_what_it_judges_without_a_field():
    from properties import runner

    stated = [n for n, (fn, _) in runner.ALL.items() if runner.takes_impl(fn)]
    assert sorted(reported.WHEN_MISSING) == sorted(stated)
    named = {f.strip() for rows in reported.WHEN_MISSING.values() for fields, _ in rows
             for f in fields.split(",")}
    assert set(reported.OPTIONAL) <= named
    doc = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "byo-traversal.md").read_text()
    table = doc.split("<!-- when-missing-begin -->\n")[1].split("\n<!-- when-missing-end -->")[0]
    assert table == reported.when_missing_table()


def test_the_pytest_entry_point_runs_the_corpus_first():
    from properties.testing import theorem_tests

    name = "no_leaf_twice_and_visit_sets"
    theorem_tests("conformance:reference_0", examples=1, theorems=[name])(name)  # passes
    with pytest.raises(AssertionError, match=r"visits a leaf twice: \(0, 0\)"):
        theorem_tests("conformance:faulty_reference_0", examples=1, theorems=[name])(name)
    with pytest.raises(ValueError, match="examples=0: a theorem needs at least 1 example"):
        theorem_tests("conformance:reference_0", examples=0)


def test_prove_calls_trace_batch_once_per_variant_not_per_tree():
    """A row with trace_batch: trail prove hands it every tree of a batch (of one width) in one
    call per (k, cull, query); ``trace`` is never called."""
    row = next(i for i, r in enumerate(C.REFERENCE_ROWS) if dict(zip(C.REFERENCE_FACTORS, r))["trace_batch"])
    impl = C.narrowed(lambda: C.reference.traversal, C.REFERENCE_FACTORS, C.REFERENCE_ROWS[row])
    calls, trees = [], []
    inner = impl.trace_batch

    def spy(bvhs, rays, **kw):
        calls.append(kw)
        trees.append(len(bvhs))
        return inner(bvhs, rays, **kw)

    impl.trace_batch = spy
    single = []
    impl.trace = lambda *a, **kw: single.append(kw)  # never asked: run() prefers trace_batch
    tiny = E.BOUNDS["tiny"]
    table, found = E.prove(tiny, traversal=E.ProtocolTraversal(impl), limit=LIMIT)
    assert found == [] and table.configurations >= LIMIT
    variants = sum(1 for c in impl.culls for q in impl.queries) * len(tiny.ks) + \
        sum(1 for c in impl.culls if c != "parent" for q in impl.queries)
    widths = {len(s) for s in E.shapes(tiny)} & {2, 3}
    assert len(calls) <= variants * len(widths) * len(E.plan(tiny, limit=LIMIT)), len(calls)
    assert sum(trees) == table.configurations * variants and max(trees) > 100 and not single
